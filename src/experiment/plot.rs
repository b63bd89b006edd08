//! Figures like the paper's Figures 4-7: per instrument and axis, the
//! measured displacement (solid) and the reference (dashed: the command
//! reached at the axis's acceleration) of every
//! velocity over time, handovers as red circles, and below them the
//! absolute error (thin). Written as SVG by hand, rasterised to PNG with
//! resvg and the bundled DejaVu Sans, so no system font is needed.

use super::StepResult;
use crate::robot::Axis;
use std::fmt::Write as _;

const W: f64 = 900.0;
const H: f64 = 640.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 190.0;
const TOP: f64 = 50.0;
/// Displacement panel and error panel heights, and the gap between them.
const H1: f64 = 360.0;
const GAP: f64 = 50.0;
const H2: f64 = 110.0;
/// At most this many points per line: the figures stay small.
const MAX_POINTS: usize = 1200;

const COLOURS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#7f7f7f",
];

/// Round tick spacing for a span.
fn tick_step(span: f64) -> f64 {
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let n = raw / mag;
    mag * if n < 1.5 {
        1.0
    } else if n < 3.5 {
        2.0
    } else if n < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    top: f64,
    height: f64,
}

impl Frame {
    fn x(&self, v: f64) -> f64 {
        LEFT + (v - self.x0) / (self.x1 - self.x0) * (W - LEFT - RIGHT)
    }
    fn y(&self, v: f64) -> f64 {
        self.top + self.height - (v - self.y0) / (self.y1 - self.y0) * self.height
    }

    fn axes(&self, s: &mut String, y_label: &str, x_label: Option<&str>) {
        let (l, r) = (LEFT, W - RIGHT);
        let _ = writeln!(
            s,
            r##"<rect x="{l}" y="{}" width="{}" height="{}" fill="none" stroke="#333"/>"##,
            self.top,
            r - l,
            self.height
        );
        let step = tick_step(self.y1 - self.y0);
        let mut v = (self.y0 / step).ceil() * step;
        while v <= self.y1 + 1e-9 {
            let y = self.y(v);
            let _ = writeln!(
                s,
                r##"<line x1="{l}" y1="{y:.1}" x2="{r}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end" font-size="12">{}</text>"##,
                l - 6.0,
                y + 4.0,
                fmt_tick(v, step)
            );
            v += step;
        }
        let step = tick_step(self.x1 - self.x0);
        let mut v = (self.x0 / step).ceil() * step;
        while v <= self.x1 + 1e-9 {
            let x = self.x(v);
            let bottom = self.top + self.height;
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" y1="{bottom}" x2="{x:.1}" y2="{:.1}" stroke="#333"/><text x="{x:.1}" y="{:.1}" text-anchor="middle" font-size="12">{}</text>"##,
                bottom + 5.0,
                bottom + 19.0,
                fmt_tick(v, step)
            );
            v += step;
        }
        let cy = self.top + self.height / 2.0;
        let _ = writeln!(
            s,
            r#"<text x="22" y="{cy:.1}" text-anchor="middle" font-size="13" transform="rotate(-90 22 {cy:.1})">{}</text>"#,
            esc(y_label)
        );
        if let Some(xl) = x_label {
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="13">{}</text>"#,
                (l + r) / 2.0,
                self.top + self.height + 38.0,
                esc(xl)
            );
        }
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    // A tick a rounding error below zero is zero, not "-0".
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

fn polyline(s: &mut String, points: impl Iterator<Item = (f64, f64)>, style: &str) {
    let mut d = String::new();
    for (x, y) in points {
        let _ = write!(d, "{x:.1},{y:.1} ");
    }
    let _ = writeln!(
        s,
        r#"<polyline fill="none" {style} points="{}"/>"#,
        d.trim_end()
    );
}

/// The SVG of one instrument and axis: every velocity (repetitions drawn
/// alike).
pub fn figure(instrument: &str, axis: Axis, runs: &[&StepResult], source: &str) -> String {
    let unit = axis.unit();
    let t_max = runs
        .iter()
        .flat_map(|r| r.samples.last().map(|s| s.t_s))
        .fold(1.0, f64::max);
    let (mut lo, mut hi) = (0.0_f64, 0.0_f64);
    let mut err_max = 0.0_f64;
    for r in runs {
        for s in &r.samples {
            lo = lo.min(s.measured.min(s.reference));
            hi = hi.max(s.measured.max(s.reference));
            err_max = err_max.max((s.measured - s.reference).abs());
        }
    }
    let pad = (hi - lo).max(1.0) * 0.05;
    let top = Frame {
        x0: 0.0,
        x1: t_max,
        y0: lo - pad,
        y1: hi + pad,
        top: TOP,
        height: H1,
    };
    let err = Frame {
        x0: 0.0,
        x1: t_max,
        y0: 0.0,
        y1: (err_max * 1.1).max(1e-3),
        top: TOP + H1 + GAP,
        height: H2,
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="DejaVu Sans">"#
    );
    let _ = writeln!(s, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let what = match axis {
        Axis::Translation => "translation",
        Axis::Rotation => "rotation",
    };
    let _ = writeln!(
        s,
        r#"<text x="{LEFT}" y="30" font-size="16" font-weight="bold">{} {what}: measured (solid), reference (dashed), handovers (red circles)</text>"#,
        esc(instrument)
    );
    let _ = writeln!(
        s,
        r##"<text x="{LEFT}" y="{:.1}" font-size="11" fill="#555">measured: {}; reference: the command, reached at the axis's acceleration</text>"##,
        H - 8.0,
        esc(source)
    );
    top.axes(&mut s, &format!("displacement [{unit}]"), None);
    err.axes(&mut s, &format!("abs. error [{unit}]"), Some("time [s]"));
    // Velocities in order, one colour each.
    let mut velocities: Vec<f64> = runs.iter().map(|r| r.step.velocity).collect();
    velocities.sort_by(f64::total_cmp);
    velocities.dedup();
    for r in runs {
        let k = velocities
            .iter()
            .position(|&v| v == r.step.velocity)
            .unwrap_or(0);
        let colour = COLOURS[k % COLOURS.len()];
        let every = r.samples.len().div_ceil(MAX_POINTS).max(1);
        let pick = || r.samples.iter().step_by(every).chain(r.samples.last());
        polyline(
            &mut s,
            pick().map(|p| (top.x(p.t_s), top.y(p.reference))),
            &format!(r#"stroke="{colour}" stroke-width="1.2" stroke-dasharray="6 4""#),
        );
        polyline(
            &mut s,
            pick().map(|p| (top.x(p.t_s), top.y(p.measured))),
            &format!(r#"stroke="{colour}" stroke-width="1.8""#),
        );
        polyline(
            &mut s,
            pick().map(|p| (err.x(p.t_s), err.y((p.measured - p.reference).abs()))),
            &format!(r#"stroke="{colour}" stroke-width="0.8""#),
        );
        for p in r.samples.iter().filter(|p| p.handover) {
            let _ = writeln!(
                s,
                r##"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="none" stroke="#d62728" stroke-width="1.2"/>"##,
                top.x(p.t_s),
                top.y(p.measured)
            );
        }
    }
    // Legend.
    let lx = W - RIGHT + 20.0;
    for (k, v) in velocities.iter().enumerate() {
        let y = TOP + 14.0 + 20.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{lx}" y1="{y}" x2="{}" y2="{y}" stroke="{}" stroke-width="2"/><text x="{}" y="{}" font-size="12">{v:+} {unit}/s</text>"#,
            lx + 24.0,
            COLOURS[k % COLOURS.len()],
            lx + 30.0,
            y + 4.0
        );
    }
    let y = TOP + 14.0 + 20.0 * velocities.len() as f64;
    let _ = writeln!(
        s,
        r##"<circle cx="{}" cy="{y}" r="3.5" fill="none" stroke="#d62728" stroke-width="1.2"/><text x="{}" y="{}" font-size="12">handover</text>"##,
        lx + 12.0,
        lx + 30.0,
        y + 4.0
    );
    s.push_str("</svg>\n");
    s
}

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Rasterises an SVG of this module to PNG.
pub fn png(svg: &str) -> Result<Vec<u8>, String> {
    let mut opt = resvg::usvg::Options {
        font_family: "DejaVu Sans".into(),
        ..Default::default()
    };
    opt.fontdb_mut().load_font_data(FONT.to_vec());
    let tree = resvg::usvg::Tree::from_str(svg, &opt).map_err(|e| format!("figure: {e}"))?;
    let size = tree.size().to_int_size();
    let mut pixmap =
        resvg::tiny_skia::Pixmap::new(size.width(), size.height()).ok_or("figure: empty size")?;
    resvg::render(
        &tree,
        resvg::tiny_skia::Transform::default(),
        &mut pixmap.as_mut(),
    );
    pixmap.encode_png().map_err(|e| format!("figure: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_read_as_numbers_near_zero_too() {
        assert_eq!(fmt_tick(-1e-17, 1.0), "0");
        assert_eq!(fmt_tick(-0.0, 0.02), "0.00");
        assert_eq!(fmt_tick(-0.04, 0.02), "-0.04");
        assert_eq!(fmt_tick(2.5, 0.5), "2.5");
    }
}
