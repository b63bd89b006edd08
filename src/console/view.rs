//! The screen, a pure function of the model.

use super::model::{CHART_WINDOW_S, Model};
use crate::drive::{self, ExchangeRequest};
use crate::input::keys::Action;
use crate::robot::{Axis, AxisCommand, CartId, PerAxis, Reference};
use ratatui::buffer::Buffer;
use ratatui::layout::{Alignment, Constraint, Layout, Rect};
use ratatui::style::Style;
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis as ChartAxis, Block, Chart, Clear, Dataset, GraphType, Paragraph, Widget, Wrap,
};

pub use super::model::{MIN_HEIGHT, MIN_WIDTH};

impl Widget for &Model {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width < MIN_WIDTH || area.height < MIN_HEIGHT {
            too_small(area, buf);
            // The one thing that must be seen whatever the size.
            if self.unheld().is_some() && area.height > 0 {
                Paragraph::new(Span::styled(
                    "NO GRIPPER HOLDS THE INSTRUMENT",
                    self.theme.alarm(),
                ))
                .alignment(Alignment::Center)
                .render(Rect { height: 1, ..area }, buf);
            }
            return;
        }
        let mid_h = ((area.height - 9) / 3).max(8);
        let health = self.report.as_ref().and_then(|r| r.link_health);
        let node = self.report.as_ref().and_then(|r| r.remote.as_ref());
        let [status, carts, mid, chart, footer] = Layout::vertical([
            Constraint::Length(1 + u16::from(health.is_some()) + u16::from(node.is_some())),
            Constraint::Length(7),
            Constraint::Length(mid_h),
            Constraint::Min(6),
            Constraint::Length(1),
        ])
        .areas(area);
        let line = |i: u16| Rect {
            y: status.y + i,
            height: 1,
            ..status
        };
        status_bar(self, line(0), buf);
        let mut next = 1;
        if let Some(v) = node {
            node_line(self, v, line(next), buf);
            next += 1;
        }
        if let Some(h) = health {
            link_health_line(self, &h, line(next), buf);
        }
        let [a, b] =
            Layout::horizontal([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(carts);
        cart_panel(self, CartId::A, a, buf);
        cart_panel(self, CartId::B, b, buf);
        let [inst, log] =
            Layout::horizontal([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(mid);
        instrument_panel(self, inst, buf);
        event_log(self, log, buf);
        let [depth, angle] =
            Layout::horizontal([Constraint::Ratio(1, 2), Constraint::Ratio(1, 2)]).areas(chart);
        chart_panel(self, Axis::Translation, depth, buf);
        chart_panel(self, Axis::Rotation, angle, buf);
        if self.exchange.is_some() {
            exchange_overlay(self, mid.union(chart), buf);
        }
        // After the overlay: a long prompt rises over the screen above it.
        footer_bar(self, footer, buf);
        if self.help {
            help_overlay(self, area, buf);
        }
    }
}

fn too_small(area: Rect, buf: &mut Buffer) {
    let text = format!(
        "terminal too small: need {MIN_WIDTH}x{MIN_HEIGHT}, have {}x{}",
        area.width, area.height
    );
    let y = area.height / 2;
    Paragraph::new(text)
        .alignment(Alignment::Center)
        .wrap(Wrap { trim: true })
        .render(
            Rect {
                y: area.y + y.saturating_sub(1),
                height: area.height - y.saturating_sub(1),
                ..area
            },
            buf,
        );
}

fn status_bar(m: &Model, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let mode = m.mode();
    let (rate, worst) = m
        .report
        .as_ref()
        .map_or((0.0, 0.0), |r| (r.rate_hz, r.worst_period_s * 1000.0));
    // Whether the control thread was granted real-time scheduling (not
    // said where nothing was asked: a replay, a test's scripted loop).
    let timing = m.report.as_ref().and_then(|r| r.timing);
    let (rt, rt_short) = match timing {
        Some(t) if t.realtime => (" real-time", " RT"),
        Some(_) => (" normal priority", ""),
        None => ("", ""),
    };
    // The input commanding motion now is emphasised. Short forms when the
    // terminal is narrow, so that every field stays visible.
    let wide = area.width >= 110;
    let keys_active = m.jog.active(m.now_s);
    let release = match (m.jog.mode(), wide) {
        (super::jog::ReleaseMode::RepeatTimeout { timeout_s }, false) => {
            format!("repeat {:.0} ms", timeout_s * 1000.0)
        }
        (mode, _) => mode.describe(),
    };
    let mut spans = vec![
        Span::styled(format!(" {} ", mode.label()), t.mode(mode)),
        Span::raw(" "),
        Span::styled(format!(" {} ", m.link_name), t.title()),
        Span::styled(
            m.assist_label()
                .map_or(String::new(), |l| format!(" ASSIST {l} ")),
            t.leader(),
        ),
        Span::styled(trial_label(m, wide), t.leader()),
        Span::styled(
            format!(" keys: {release} "),
            if keys_active {
                t.leader()
            } else {
                Style::new()
            },
        ),
        pad_status(m, if wide { 24 } else { 10 }),
        Span::raw(if wide {
            format!(" control loop {rate:.0} Hz{rt}, worst period {worst:.1} ms ")
        } else {
            format!(" {rate:.0} Hz{rt_short}, worst {worst:.1} ms ")
        }),
    ];

    if m.report.as_ref().is_some_and(|r| r.stale_command) {
        spans.push(Span::styled(" INPUT STALE ", t.alarm()));
    }
    if let Some(e) = m.report.as_ref().and_then(|r| r.link_error.as_ref()) {
        spans.push(Span::styled(format!(" {e} "), t.alarm()));
    }
    Paragraph::new(Line::from(spans)).render(area, buf);
}

/// The serial link's health: the wire's round trip, rate and errors.
/// The running trial: number, target (when wide: the log names it too),
/// clock against its limit, branch insertions.
fn trial_label(m: &Model, wide: bool) -> String {
    let Some(a) = &m.trials.active else {
        return String::new();
    };
    let clock = |s: f64| {
        let s = s.max(0.0) as u64;
        format!("{}:{:02}", s / 60, s % 60)
    };
    format!(
        " TRIAL {}{} {}/{} br {} ",
        a.number,
        if wide {
            format!(" {}", a.target)
        } else {
            String::new()
        },
        clock(m.now_s - a.started_s),
        clock(m.trials.time_limit_s),
        a.branch_insertions
    )
}

/// A robot node's view: who holds control, its state, the round trip and
/// the operator loop.
fn node_line(m: &Model, v: &crate::control::RemoteView, area: Rect, buf: &mut Buffer) {
    use crate::control::OperatingState;
    let t = &m.theme;
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    let control = match (&v.holder, v.holds_control, v.observer) {
        (_, true, _) => "control: this console".to_string(),
        (Some(h), false, true) => format!("observing; control: {h}"),
        (Some(h), false, false) => format!("control: {h} (read-only here)"),
        (None, _, true) => "observing; control: nobody".to_string(),
        (None, _, false) => "control: nobody".to_string(),
    };
    let name = match v.state {
        OperatingState::Enabled => "ENABLED",
        OperatingState::Paused => "PAUSED",
        OperatingState::Fault => "FAULT",
    };
    let state = match (v.state, &v.hold) {
        (OperatingState::Enabled, _) | (_, None) => name.to_string(),
        (_, Some(why)) => format!("{name}: {why}"),
    };
    let mut spans = vec![
        Span::styled(" NODE ", t.title()),
        Span::raw(format!(" {control}  ")),
        Span::styled(
            format!(" {state} "),
            if v.state == OperatingState::Enabled {
                Style::new()
            } else {
                t.alarm()
            },
        ),
        Span::raw(format!(
            "  round trip {} ms  loop {} ms  {} consoles",
            ms(v.rtt_ms),
            ms(v.loop_age_ms),
            v.present.len()
        )),
    ];
    if v.speed_scale < 1.0 {
        spans.push(Span::styled(
            format!("  SPEED x{:.1}: slow link ", v.speed_scale),
            t.alarm(),
        ));
    }
    Paragraph::new(Line::from(spans)).render(area, buf);
}

fn link_health_line(m: &Model, h: &crate::link::LinkHealth, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    let errors = h.lost_frames + h.bad_frames_in + h.bad_frames_out + h.out_of_order;
    let spans = vec![
        Span::styled(" LINK ", t.title()),
        Span::raw(format!(
            " round trip {} ms (max {} ms)  telemetry {:.0} Hz  ",
            ms(h.rtt_ms),
            ms(h.rtt_max_ms),
            h.telemetry_hz
        )),
        Span::styled(
            format!("age {:.0} ms", h.age_ms),
            if h.age_ms > 1000.0 * crate::link::serial::TELEMETRY_TIMEOUT_S {
                t.alarm()
            } else {
                Style::new()
            },
        ),
        Span::styled(
            format!(
                "  lost {}  bad in {} out {}  late {} ",
                h.lost_frames, h.bad_frames_in, h.bad_frames_out, h.out_of_order
            ),
            if errors > 0 { t.leader() } else { Style::new() },
        ),
    ];
    let mut spans = spans;
    if let Some(planned) = h.slow_link_planned_ms {
        // The drive slows for it: say why the instrument is slower.
        spans.push(Span::styled(
            format!(" SLOW LINK: planned for {planned:.0} ms "),
            t.alarm(),
        ));
    }
    Paragraph::new(Line::from(spans)).render(area, buf);
}

/// The gamepad in a few words: which, and whether it may command motion.
fn pad_status(m: &Model, name_chars: usize) -> Span<'static> {
    use super::model::PadSupport;
    let t = &m.theme;
    match &m.pad_support {
        PadSupport::Off => Span::raw(" pad off "),
        PadSupport::Unavailable(_) => Span::styled(" pad unavailable ", t.dim()),
        PadSupport::On => match m.pads.active_name() {
            None => Span::raw(" pad none "),
            Some(name) => {
                let name: String = name.chars().take(name_chars).collect();
                let state = if !m.pads.enabled() {
                    "disabled"
                } else if !m.pads.armed() {
                    "CENTRE STICK"
                } else {
                    "ENABLED"
                };
                let style = if m.pad_velocity(m.now_s) != crate::robot::PerAxis::new(0.0, 0.0) {
                    t.leader()
                } else {
                    Style::new()
                };
                Span::styled(format!(" pad {name} {state} "), style)
            }
        },
    }
}

/// A stroke drawn as text: `|` hard ends, `+` home, `:` usable ends, `#`
/// the cart. The hard ends always show; marks that would fall on them are
/// drawn one cell inside.
fn stroke_bar(width: usize, half: f64, usable: Option<f64>, pos: f64) -> String {
    if width < 5 {
        return String::new();
    }
    let col = |x: f64| -> usize {
        let f = ((x + half) / (2.0 * half)).clamp(0.0, 1.0);
        ((f * (width - 1) as f64).round() as usize).clamp(1, width - 2)
    };
    let mut cells = vec!['-'; width];
    cells[0] = '|';
    cells[width - 1] = '|';
    if let Some(u) = usable {
        let u = u.abs().min(half);
        cells[col(-u)] = ':';
        cells[col(u)] = ':';
    }
    cells[col(0.0)] = '+';
    cells[col(pos)] = '#';
    cells.into_iter().collect()
}

fn fmt_command(c: Option<AxisCommand>) -> String {
    match c {
        // + 0.0 turns a negative zero into zero: "-0.0" reads as motion.
        Some(AxisCommand::Velocity(v)) => format!("{:+6.1}", v + 0.0),
        Some(AxisCommand::Position(0.0)) => "  home".into(),
        Some(AxisCommand::Position(x)) => format!("to{x:+4.0}"),
        None => "     -".into(),
    }
}

fn cart_panel(m: &Model, cart: CartId, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let report = m.report.as_ref();
    let leader = report
        .and_then(|r| r.drive)
        .map(|d| d.leader)
        .unwrap_or(CartId::A);
    let role = if leader == cart {
        Span::styled(" LEADER ", t.leader())
    } else {
        Span::styled(" FOLLOWER ", t.follower())
    };
    let block = Block::bordered().title(Line::from(vec![
        Span::styled(format!(" Cart {cart} "), t.title()),
        role,
    ]));
    let inner = block.inner(area);
    block.render(area, buf);

    let tel = report.and_then(|r| r.telemetry).map(|tel| tel.carts[cart]);
    let setpoint = report.and_then(|r| r.drive).map(|d| d.setpoint.carts[cart]);
    let Some(c) = tel else {
        Paragraph::new("no telemetry").render(inner, buf);
        return;
    };
    let grip_for = (m.now_s - c.grip_since_s).max(0.0);
    let bar_w = (inner.width as usize).saturating_sub(14);
    let usable = |axis: Axis| -> Option<f64> {
        report
            .and_then(|r| r.drive)
            .and_then(|d| d.usable_end[axis])
            .or_else(|| {
                let speed = m.speed()[axis];
                drive::usable_end_at(m.settings.strategy, &m.settings.drive, axis, speed)
            })
    };
    let mut lines = vec![Line::from(vec![
        Span::raw("grip "),
        Span::styled(format!("{:<9}", c.grip.label()), t.grip(c.grip)),
        Span::raw(format!(" {grip_for:6.1} s")),
    ])];
    for axis in Axis::ALL {
        let p = &m.settings.axes[axis];
        let (name, unit, prec) = match axis {
            Axis::Translation => ("T ", "mm ", 2),
            Axis::Rotation => ("R ", "deg", 1),
        };
        // An unreferenced cart's position is its drivers' count from
        // power-up: no place in the stroke to draw.
        let line = match c.reference {
            Reference::Referenced => format!(
                "{name}{} {:+7.prec$} {unit}",
                stroke_bar(bar_w, p.half_stroke(), usable(axis), c.axes[axis].position),
                c.axes[axis].position,
            ),
            Reference::Referencing => format!("{name}position unknown: referencing"),
            Reference::Unreferenced => format!("{name}position unknown: not referenced"),
        };
        lines.push(Line::from(line));
    }
    for axis in Axis::ALL {
        let (name, unit) = match axis {
            Axis::Translation => ("T", "mm/s"),
            Axis::Rotation => ("R", "deg/s"),
        };
        lines.push(Line::from(format!(
            "{name} cmd {} act {:+6.1} {unit}",
            fmt_command(setpoint.map(|s| s.axes[axis])),
            c.axes[axis].velocity
        )));
    }
    Paragraph::new(lines).render(inner, buf);
}

fn instrument_panel(m: &Model, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let block = Block::bordered().title(Span::styled(
        format!(
            " {}, {} strategy ",
            m.profile().name,
            m.settings.strategy.as_str()
        ),
        t.title(),
    ));
    let inner = block.inner(area);
    block.render(area, buf);
    let Some(r) = &m.report else {
        Paragraph::new("waiting for the robot").render(inner, buf);
        return;
    };
    let commanded = r.drive.map(|d| d.commanded).unwrap_or_default();
    let lim = m.settings.axes.map(|_, p| p.velocity_limit);
    let mut lines = vec![
        Line::from(format!(
            "depth {:+8.2} mm  angle {:+7.1} deg",
            r.instrument.trans, r.instrument.rot
        )),
        Line::from(format!(
            "T cmd {:+6.1} act {:+6.1} mm/s",
            commanded.trans + 0.0,
            r.instrument_velocity.trans + 0.0
        )),
        Line::from(format!(
            "R cmd {:+6.1} act {:+6.1} deg/s",
            commanded.rot + 0.0,
            r.instrument_velocity.rot + 0.0
        )),
        Line::from(format!(
            "speed {} of {} mm/s, {} deg/s",
            m.speed_name(),
            lim.trans,
            lim.rot
        )),
    ];
    let faults = Span::styled(
        format!("faults {}", m.fault_count),
        if m.fault_count > 0 {
            t.alarm()
        } else {
            Style::new()
        },
    );
    lines.push(Line::from(vec![
        Span::raw(format!("handovers {}  ", r.handovers)),
        faults,
    ]));
    if m.pads.active_name().is_some() {
        let (x, y) = m.pads.stick();
        let v = m.pad_velocity(m.now_s);
        lines.push(Line::from(format!(
            "pad x {x:+.2} y {y:+.2} -> T {:+.1} R {:+.1}",
            v.trans, v.rot
        )));
    }
    if let Some(last_known) = m.unheld() {
        let text = if last_known {
            " NO GRIPPER HOLDS THE INSTRUMENT (last telemetry) "
        } else {
            " NO GRIPPER HOLDS THE INSTRUMENT "
        };
        lines.insert(0, Line::from(Span::styled(text, t.alarm())));
    }
    Paragraph::new(lines).render(inner, buf);
}

fn event_log(m: &Model, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let block = Block::bordered().title(Span::styled(" Events ", t.title()));
    let inner = block.inner(area);
    block.render(area, buf);
    let n = inner.height as usize;
    let lines: Vec<Line> = m
        .log
        .iter()
        .skip(m.log.len().saturating_sub(n))
        .map(|e| {
            Line::from(Span::styled(
                format!("{:8.2} {}", e.time_s, e.text),
                t.severity(e.severity),
            ))
        })
        .collect();
    Paragraph::new(lines).render(inner, buf);
}

fn chart_panel(m: &Model, axis: Axis, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    let now = m.report.as_ref().map_or(m.now_s, |r| r.time_s);
    let x0 = now - CHART_WINDOW_S;
    let pick = |v: PerAxis<f64>| v[axis];
    let ideal: Vec<(f64, f64)> = m
        .chart
        .samples
        .iter()
        .map(|s| (s.time_s - now, pick(s.ideal)))
        .collect();
    let actual: Vec<(f64, f64)> = m
        .chart
        .samples
        .iter()
        .map(|s| (s.time_s - now, pick(s.actual)))
        .collect();
    let marks: Vec<(f64, f64)> = m
        .chart
        .handovers
        .iter()
        .filter(|(h, _)| *h >= x0)
        .map(|(h, v)| (h - now, pick(*v)))
        .collect();
    let (lo, hi) = ideal
        .iter()
        .chain(actual.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, y)| {
            (lo.min(y), hi.max(y))
        });
    let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 0.0) };
    let pad = ((hi - lo) * 0.1).max(match axis {
        Axis::Translation => 1.0,
        Axis::Rotation => 5.0,
    });
    let (lo, hi) = (lo - pad, hi + pad);
    let (title, unit) = match axis {
        Axis::Translation => (" Depth: ideal . actual | handover \u{2588} ", "mm"),
        Axis::Rotation => (" Angle: ideal . actual | handover \u{2588} ", "deg"),
    };
    let datasets = vec![
        Dataset::default()
            .name("ideal")
            .marker(Marker::Dot)
            .graph_type(GraphType::Scatter)
            .style(t.ideal())
            .data(&ideal),
        Dataset::default()
            .name("actual")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(t.actual())
            .data(&actual),
        Dataset::default()
            .name("handover")
            .marker(Marker::Block)
            .graph_type(GraphType::Scatter)
            .style(t.handover())
            .data(&marks),
    ];
    Chart::new(datasets)
        .block(Block::bordered().title(Span::styled(title, t.title())))
        .legend_position(None)
        .x_axis(ChartAxis::default().bounds([-CHART_WINDOW_S, 0.0]).labels([
            Line::from(format!("-{CHART_WINDOW_S:.0} s")),
            Line::from("now"),
        ]))
        .y_axis(ChartAxis::default().bounds([lo, hi]).labels([
            Line::from(format!("{lo:.0}")),
            Line::from(format!("{hi:.0} {unit}")),
        ]))
        .render(area, buf);
}

/// The main keys, most important first; as many as fit. Under an E-STOP
/// the key that resets it comes first, under HOLD the one that resumes. A
/// pending prompt takes the footer's place; one longer than the footer is
/// wide rises above it, wrapped, so no part of the question is cut.
fn footer_bar(m: &Model, area: Rect, buf: &mut Buffer) {
    if let Some(p) = m.prompt_text() {
        let text = format!(" {p} ");
        if text.chars().count() <= area.width as usize {
            Paragraph::new(Line::from(Span::styled(text, m.theme.alarm()))).render(area, buf);
        } else {
            prompt_popup(m, &p, area, buf);
        }
        return;
    }
    let k = &m.keymap;
    let mut items = vec![
        (k.label(Action::EStop), "E-STOP"),
        (k.label(Action::Stop), "stop"),
        (
            k.label(Action::Hold),
            if m.stops.hold { "resume" } else { "hold" },
        ),
        (k.label(Action::Help), "help"),
        (k.label(Action::Quit), "quit"),
        (
            format!("{} {}", k.label(Action::Insert), k.label(Action::Retract)),
            "in/out",
        ),
        (
            format!(
                "{} {}",
                k.label(Action::RotatePositive),
                k.label(Action::RotateNegative)
            ),
            "rotate +/-",
        ),
        (k.label(Action::SpeedPreset), "speed"),
        (k.label(Action::Reset), "reset"),
    ];
    if m.stops.estop {
        let reset = items.pop().map(|(key, _)| (key, "reset E-STOP"));
        items.insert(0, reset.unwrap_or_default());
    } else if m.stops.hold {
        let hold = items.remove(2);
        items.insert(0, hold);
    } else if m.unreferenced() && m.referencing.is_none() {
        // The one way on from here, first.
        items.insert(0, (k.label(Action::Reference), "reference the carts"));
    }
    let mut spans = Vec::new();
    let mut used = 0usize;
    for (keys, name) in items {
        let w = keys.chars().count() + name.len() + 3;
        if used + w > area.width as usize {
            break;
        }
        used += w;
        spans.push(Span::styled(format!(" {keys}"), m.theme.title()));
        spans.push(Span::raw(format!(" {name} ")));
    }
    Paragraph::new(Line::from(spans)).render(area, buf);
}

/// A prompt too long for the footer: a box over the bottom of the screen,
/// its lower edge on the footer line.
fn prompt_popup(m: &Model, text: &str, footer: Rect, buf: &mut Buffer) {
    let inner_w = footer.width.saturating_sub(4).max(1) as usize;
    // Word-wrapped as the paragraph will wrap it, to size the box.
    let mut lines = 1usize;
    let mut col = 0usize;
    for word in text.split_whitespace() {
        let w = word.chars().count();
        if col > 0 && col + 1 + w > inner_w {
            lines += 1;
            col = w;
        } else {
            col += w + usize::from(col > 0);
        }
    }
    let height = (lines as u16 + 2).min(footer.y + 1);
    let area = Rect {
        x: footer.x,
        y: footer.y + 1 - height,
        width: footer.width,
        height,
    };
    Clear.render(area, buf);
    Paragraph::new(Span::styled(text.to_string(), m.theme.alarm()))
        .wrap(Wrap { trim: true })
        .block(Block::bordered().border_style(m.theme.alarm()))
        .render(area, buf);
}

/// The exchange: where it is, the warning while no gripper holds, the
/// profiles to load and what the keys do.
fn exchange_overlay(m: &Model, area: Rect, buf: &mut Buffer) {
    let Some(e) = m.exchange else { return };
    let t = &m.theme;
    let phase = e.phase.map_or("starting", |p| p.describe());
    let free = e.phase.is_some_and(|p| p.instrument_free());
    let k = &m.keymap;
    let mut lines = vec![Line::from(format!("now: {phase}"))];
    if free {
        lines.push(Line::from(Span::styled(
            " NO GRIPPER HOLDS THE INSTRUMENT: lift it out, lay the next in from above ",
            t.alarm(),
        )));
    } else {
        lines.push(Line::from(
            "the instrument is held while the carts move to the loading pose",
        ));
    }
    for (i, p) in m.settings.profiles.iter().enumerate() {
        let mark = if i == e.selected { ">" } else { " " };
        let loaded = if i == m.instrument && e.request == ExchangeRequest::Open {
            "  (loaded before)"
        } else {
            ""
        };
        let style = if i == e.selected {
            t.title()
        } else {
            Style::new()
        };
        lines.push(Line::from(Span::styled(
            format!(" {mark} {} {}{loaded}", i + 1, p.name),
            style,
        )));
    }
    // A stop in force says so, and what Enter and n do meanwhile.
    let stopped = if m.stops.estop {
        Some(format!(
            "E-STOP: {} resets; {} or {} clamp after that",
            k.label(Action::Reset),
            k.label(Action::Confirm),
            k.label(Action::Cancel)
        ))
    } else if m.stops.hold {
        Some(format!(
            "HOLD{}: {} resumes; {} or {} clamp after that",
            if m.stops.link_fault {
                " (link fault)"
            } else {
                ""
            },
            k.label(Action::Hold),
            k.label(Action::Confirm),
            k.label(Action::Cancel)
        ))
    } else if m.stops.stopped {
        Some(format!(
            "stopped: {} or {} goes on (clamps)",
            k.label(Action::Confirm),
            k.label(Action::Cancel)
        ))
    } else {
        None
    };
    lines.push(Line::from(if let Some(s) = stopped {
        s
    } else if e.request == ExchangeRequest::Close {
        "clamping ...".to_string()
    } else {
        format!(
            "1-{} choose, {} clamps it ({}), {} cancels (clamps again)",
            m.settings.profiles.len(),
            k.label(Action::Confirm),
            if free { "ready" } else { "when open" },
            k.label(Action::Cancel)
        )
    }));
    let w = 78.min(area.width);
    let h = (lines.len() as u16 + 2).min(area.height);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    Clear.render(r, buf);
    let elapsed = m.now_s - e.started_s;
    Paragraph::new(lines)
        .block(Block::bordered().title(Span::styled(
            format!(" INSTRUMENT EXCHANGE {elapsed:.1} s "),
            t.mode(super::model::Mode::Exchange),
        )))
        .render(r, buf);
}

fn help_overlay(m: &Model, area: Rect, buf: &mut Buffer) {
    let t = &m.theme;
    // Bindings in two columns, then the input modes.
    let entries: Vec<Line> = m
        .keymap
        .iter()
        .map(|(action, _)| {
            Line::from(vec![
                Span::styled(format!("{:<9}", m.keymap.label(action)), t.title()),
                Span::raw(format!("{:<28}", action.describe())),
            ])
        })
        .collect();
    let half = entries.len().div_ceil(2);
    let mut lines: Vec<Line> = (0..half)
        .map(|i| {
            let mut spans = entries[i].spans.clone();
            if let Some(right) = entries.get(i + half) {
                spans.push(Span::raw(" "));
                spans.extend(right.spans.iter().cloned());
            }
            Line::from(spans)
        })
        .collect();
    lines.push(Line::from(""));
    let step = m.step();
    lines.push(Line::from(format!(
        "keyboard: {}: {}",
        m.jog.mode().describe(),
        match m.jog.mode() {
            super::jog::ReleaseMode::Native => "motion lasts while a key is held".to_string(),
            super::jog::ReleaseMode::RepeatTimeout { .. } => {
                format!("a press {} mm / {} deg, hold to move", step.trans, step.rot)
            }
        }
    )));
    if m.pad_support == super::model::PadSupport::On {
        let p = &m.pads.mapping;
        lines.push(Line::from(vec![
            Span::styled(format!("pad {} held ", p.enable), t.title()),
            Span::raw("enables the left stick: Y in/out, X rotate; D-pad steps"),
        ]));
        lines.push(Line::from(format!(
            "pad {} stop, {} hold, {} speed, {} E-STOP, {}+{} reset",
            p.stop, p.hold, p.speed_preset, p.estop, p.reset[0], p.reset[1]
        )));
    }
    let presets: Vec<String> = m
        .settings
        .presets_pct
        .iter()
        .map(|p| format!("{p:.0}%"))
        .collect();
    lines.push(Line::from(format!(
        "speed presets {} of the limits",
        presets.join(", ")
    )));
    let w = 78.min(area.width);
    // Between the status bar and the footer (the mode stays in sight) when
    // it fits there, without the blank line if need be; else over them.
    let inner = area.height.saturating_sub(2);
    if lines.len() as u16 + 2 > inner && (lines.len() as u16) < inner {
        lines.remove(half);
    }
    let (top, room) = if lines.len() as u16 + 2 <= inner {
        (area.y + 1, inner)
    } else {
        (area.y, area.height)
    };
    let h = (lines.len() as u16 + 2).min(room);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: top + (room - h) / 2,
        width: w,
        height: h,
    };
    Clear.render(r, buf);
    Paragraph::new(lines)
        .block(Block::bordered().title(Span::styled(" Keys (? closes) ", t.title())))
        .render(r, buf);
}
