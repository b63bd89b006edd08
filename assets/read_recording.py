"""Read a roboevi recording with the official MCAP reader (pip install mcap).

Works for a whole recording and for one cut short by a kill or a full disk:
the reader goes through the file from its start, and a cut file simply ends
with its last whole chunk (at most a quarter second before the cut).

    python3 read_recording.py session-2026-12-14T18-20-51Z.mcap
"""

import json
import struct
import sys
from collections import Counter

from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader


def messages(path):
    """Yields (topic, log time in ns, message as a dict) for every message."""
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                yield channel.topic, message.log_time, json.loads(message.data)
        except (EndOfFile, struct.error):
            # A cut recording: everything before its last whole chunk was read.
            return


if __name__ == "__main__":
    counts = Counter(topic for topic, _, _ in messages(sys.argv[1]))
    print(json.dumps(counts, sort_keys=True))
