//! A recording's time series as CSV: one row per control report, columns
//! named with their units, for pandas (`pd.read_csv`) or MATLAB
//! (`readtable`).

use crate::control::ControlReport;
use crate::robot::{CartId, PerCart};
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

fn quoted(s: &str) -> String {
    crate::experiment::report::csv_field(s)
}

pub fn write_row(w: &mut impl Write, r: &ControlReport) -> io::Result<()> {
    let t = r.telemetry.as_ref();
    let cart = |c: CartId| match t {
        Some(t) => {
            let ct = &t.carts[c];
            format!(
                "{:.5},{:.5},{:.5},{:.5},{}",
                ct.axes.trans.position,
                ct.axes.trans.velocity,
                ct.axes.rot.position,
                ct.axes.rot.velocity,
                ct.grip.label()
            )
        }
        None => ",,,,".into(),
    };
    let carts = PerCart([cart(CartId::A), cart(CartId::B)]);
    let d = r.drive.as_ref();
    writeln!(
        w,
        "{:.5},{},{},{},{},{},{},{},{:.5},{:.5},{:.5},{:.5},{},{},{:.5},{:.5},{},{},{},{},{},{}",
        r.time_s,
        opt(t.map(|t| t.time_s)),
        carts[CartId::A],
        carts[CartId::B],
        d.map_or("", |d| if d.leader == CartId::A { "A" } else { "B" }),
        d.map_or(String::new(), |d| format!("{:?}", d.phase).to_lowercase()),
        opt(d.map(|d| d.commanded.trans)),
        opt(d.map(|d| d.commanded.rot)),
        r.instrument.trans,
        r.instrument.rot,
        r.ideal.trans,
        r.ideal.rot,
        opt(r.truth.map(|t| t.trans)),
        opt(r.truth.map(|t| t.rot)),
        r.instrument_velocity.trans,
        r.instrument_velocity.rot,
        u8::from(d.is_some_and(|d| d.handover)),
        r.handovers,
        r.instrument_index,
        u8::from(r.stale_command),
        quoted(
            &r.link_error
                .as_ref()
                .map_or(String::new(), |e| e.to_string())
        ),
        quoted(&r.faults.join("; ")),
    )
}

/// Writes every control report of a recording as it is read (one message
/// in memory at a time); returns the rows written and the console time of
/// the last message.
pub fn csv(stream: &mut super::Stream, w: &mut impl Write) -> io::Result<(usize, f64)> {
    writeln!(w, "{HEADER}")?;
    let mut n = 0;
    let mut last_s = 0.0;
    for stamp in stream {
        last_s = stamp.time_s;
        if let super::Entry::Control(r) = &stamp.entry {
            write_row(w, r)?;
            n += 1;
        }
    }
    w.flush()?;
    Ok((n, last_s))
}
