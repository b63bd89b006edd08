//! A recording's time series as CSV: one row per control report, columns
//! named with their units, for pandas (`pd.read_csv`) or MATLAB
//! (`readtable`).

use crate::control::ControlReport;
use crate::robot::CartId;
use std::io::{self, Write};

pub const HEADER: &str = "time_s,robot_time_s,\
a_trans_mm,a_trans_mm_s,a_rot_deg,a_rot_deg_s,a_grip,\
b_trans_mm,b_trans_mm_s,b_rot_deg,b_rot_deg_s,b_grip,\
leader,phase,cmd_trans_mm_s,cmd_rot_deg_s,\
depth_mm,angle_deg,ideal_depth_mm,ideal_angle_deg,true_depth_mm,true_angle_deg,\
inst_mm_s,inst_deg_s,handover,handovers,instrument,stale_command,link_error,faults";

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.5}"))
}

fn num(v: f64) -> String {
    format!("{v:.5}")
}

/// One control report as a row, in the order of `HEADER`.
pub fn row(r: &ControlReport) -> Vec<String> {
    let t = r.telemetry.as_ref();
    let mut out = vec![num(r.time_s), opt(t.map(|t| t.time_s))];
    for c in [CartId::A, CartId::B] {
        match t {
            Some(t) => {
                let ct = &t.carts[c];
                out.extend([
                    num(ct.axes.trans.position),
                    num(ct.axes.trans.velocity),
                    num(ct.axes.rot.position),
                    num(ct.axes.rot.velocity),
                    ct.grip.label().to_string(),
                ]);
            }
            None => out.extend(std::iter::repeat_n(String::new(), 5)),
        }
    }
    let d = r.drive.as_ref();
    out.extend([
        d.map_or("", |d| if d.leader == CartId::A { "A" } else { "B" })
            .to_string(),
        d.map_or(String::new(), |d| format!("{:?}", d.phase).to_lowercase()),
        opt(d.map(|d| d.commanded.trans)),
        opt(d.map(|d| d.commanded.rot)),
        num(r.instrument.trans),
        num(r.instrument.rot),
        num(r.ideal.trans),
        num(r.ideal.rot),
        opt(r.truth.map(|t| t.trans)),
        opt(r.truth.map(|t| t.rot)),
        num(r.instrument_velocity.trans),
        num(r.instrument_velocity.rot),
        u8::from(d.is_some_and(|d| d.handover)).to_string(),
        r.handovers.to_string(),
        r.instrument_index.to_string(),
        u8::from(r.stale_command).to_string(),
        r.link_error
            .as_ref()
            .map_or(String::new(), |e| e.to_string()),
        r.faults.join("; "),
    ]);
    out
}

/// Writes every control report of a recording as it is read (one message
/// in memory at a time); returns the rows written and the console time of
/// the last message.
pub fn csv(stream: &mut super::Stream, w: &mut impl Write) -> io::Result<(usize, f64)> {
    let mut out = csv::Writer::from_writer(w);
    out.write_record(HEADER.split(','))?;
    let mut n = 0;
    let mut last_s = 0.0;
    for stamp in stream {
        last_s = stamp.time_s;
        if let super::Entry::Control(r) = &stamp.entry {
            out.write_record(row(r))?;
            n += 1;
        }
    }
    out.flush()?;
    Ok((n, last_s))
}
