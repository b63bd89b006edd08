//! The firmware core's cost on this machine, as a first estimate for a
//! Cortex-M0+: the size of its whole state, and the time of its worst
//! cycle (a full setpoint received and judged, the telemetry encoded, a
//! cart near its hard end so the braking limit is computed) next to a
//! quiet one. `cargo bench -p roboevi-firmware`.

use roboevi_firmware::{Firmware, Identity, ROBOEVI, Readings, TicReading};
use roboevi_protocol::{Message, WireAxis, WireCart};
use std::hint::black_box;
use std::time::Instant;

fn setpoint(seq: u32) -> Message {
    let cart = WireCart {
        trans: WireAxis {
            position_mode: false,
            value: 10.0,
        },
        rot: WireAxis {
            position_mode: false,
            value: 20.0,
        },
        clamp: true,
    };
    Message::Setpoint {
        seq,
        ttl_ms: 10,
        enable: true,
        exchange: false,
        carts: [cart; 2],
    }
}

/// Nanoseconds per call of `f`, the least of `rounds` rounds of `n`.
fn time(rounds: usize, n: usize, mut f: impl FnMut(usize)) -> f64 {
    (0..rounds)
        .map(|_| {
            let t = Instant::now();
            for i in 0..n {
                f(i);
            }
            t.elapsed().as_nanos() as f64 / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let mut fw = Firmware::boot(Identity::roboevi(ROBOEVI), 1, 0);
    let mut near_end: Readings = [[Some(TicReading::default()); 2]; 2];
    for cart in &mut near_end {
        let r = cart[0].as_mut().unwrap();
        r.position = (8.6 * 400.0) as i32 + Identity::roboevi(ROBOEVI).home_steps(0);
        r.velocity = 10 * 400 * 10_000;
        cart[1].as_mut().unwrap().velocity = (20.0 * 35.5556 * 10_000.0) as i32;
    }
    fw.cycle(0, &near_end);
    fw.receive(
        &Message::Arm {
            seq: 1,
            instrument_mm_s: 19.0,
            instrument_deg_s: 52.0,
        }
        .encode(),
        0,
        |_| {},
    );
    let frames: Vec<_> = (1..=200_000u32).map(|s| setpoint(s).encode()).collect();
    let mut t_us = 0u64;
    let worst = time(5, frames.len(), |i| {
        t_us += 5_000;
        fw.receive(black_box(&frames[i]), t_us, |_| {});
        black_box(fw.cycle(t_us, black_box(&near_end)));
    });
    // Every setpoint judged and applied, none refused: the worst path.
    assert_eq!(fw.refused().0, 0, "the bench's setpoints are refused");
    let mut quiet = Firmware::boot(Identity::roboevi(ROBOEVI), 1, 0);
    let still: Readings = [[Some(TicReading::default()); 2]; 2];
    let mut q_us = 0u64;
    let idle = time(5, 200_000, |_| {
        q_us += 5_000;
        black_box(quiet.cycle(q_us, black_box(&still)));
    });
    println!(
        "firmware state: {} bytes (Firmware, the whole of it, decoder buffers included)",
        std::mem::size_of::<Firmware>()
    );
    println!("cycle, setpoint received + judged + braking limit + telemetry: {worst:.0} ns");
    println!(
        "cycle, disarmed and still (telemetry only): {idle:.0} ns (ratio {:.2})",
        worst / idle
    );
}
