//! Drawing: a pure function of the app state. Works in 80 x 24 and adapts to any size; the
//! selection is shown by a marker and reverse video, so no colour is needed to read it.

use ratatui::Frame;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Block, Borders, Cell, Clear, Gauge, List, ListItem, ListState, Paragraph, Row, Table, Tabs,
    Wrap,
};

use super::app::{App, FOOTER_KEYS, GLOBAL_KEYS, Mode, Tab};
use super::cable_view;
use super::jobs::JobStatus;

pub fn draw(f: &mut Frame, app: &App) {
    let area = f.area();
    if area.width < 10 || area.height < 5 {
        f.render_widget(Paragraph::new("dlo: enlarge the terminal"), area);
        return;
    }
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(1),
            Constraint::Min(3),
            Constraint::Length(1),
            Constraint::Length(1),
        ])
        .split(area);
    let titles: Vec<Line> = Tab::ALL
        .iter()
        .enumerate()
        .map(|(i, t)| Line::from(format!("{} {}", i + 1, t.title())))
        .collect();
    let idx = Tab::ALL.iter().position(|t| *t == app.tab).unwrap_or(0);
    f.render_widget(
        Tabs::new(titles)
            .select(idx)
            .highlight_style(Style::default().add_modifier(Modifier::REVERSED | Modifier::BOLD))
            .divider("|"),
        rows[0],
    );
    let body = rows[1];
    match app.tab {
        Tab::Datasets => datasets(f, app, body),
        Tab::Checkpoints => checkpoints(f, app, body),
        Tab::Experiments => experiments(f, app, body),
        Tab::Jobs => jobs(f, app, body),
    }
    f.render_widget(Paragraph::new(app.message.as_str()), rows[2]);
    let keys: Vec<String> = app
        .tab
        .keys()
        .iter()
        .chain(FOOTER_KEYS)
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    f.render_widget(
        Paragraph::new(keys.join("  ")).style(Style::default().add_modifier(Modifier::DIM)),
        rows[3],
    );
    match &app.mode {
        Mode::Help => help(f, app, area),
        Mode::Form(form) => {
            let h = (form.fields.len() as u16 + 4).min(area.height);
            let w = 60.min(area.width);
            let r = Rect {
                x: area.x + (area.width - w) / 2,
                y: area.y + (area.height.saturating_sub(h)) / 2,
                width: w,
                height: h,
            };
            f.render_widget(Clear, r);
            let mut lines: Vec<Line> = form
                .fields
                .iter()
                .enumerate()
                .map(|(i, fl)| {
                    let marker = if i == form.focus { ">" } else { " " };
                    let value = if fl.choices.is_empty() {
                        format!("{}_", fl.value)
                    } else {
                        format!("< {} >", fl.value)
                    };
                    let style = if i == form.focus {
                        Style::default().add_modifier(Modifier::REVERSED)
                    } else {
                        Style::default()
                    };
                    Line::from(vec![
                        Span::raw(format!("{marker} {:<16}", fl.label)),
                        Span::styled(value, style),
                    ])
                })
                .collect();
            lines.push(Line::from("Enter start  Esc cancel  ←→ choose  ↑↓ field"));
            f.render_widget(
                Paragraph::new(lines).block(
                    Block::default()
                        .borders(Borders::ALL)
                        .title(form.title.as_str()),
                ),
                r,
            );
        }
        Mode::Normal => {}
    }
}

/// The list (left) and detail (right) panes of a view; side by side when wide enough.
fn split(area: Rect) -> (Rect, Rect) {
    let dir = if area.width >= 70 {
        Direction::Horizontal
    } else {
        Direction::Vertical
    };
    let c = Layout::default()
        .direction(dir)
        .constraints([Constraint::Percentage(42), Constraint::Percentage(58)])
        .split(area);
    (c[0], c[1])
}

/// A list of `(name, note)` entries, each shown as `name  note` and fitted to the pane
/// ([`fit_entry`]): a name too long for it is shortened in the middle (`equ…n-bf16`), so that
/// the note and the end of the name, where names like `...-bf16` and `...-f32` differ, stay
/// visible.
fn list(f: &mut Frame, area: Rect, title: &str, items: Vec<(String, String)>, selected: usize) {
    let empty = items.is_empty();
    // Inside the borders, less the highlight symbol.
    let width = (area.width as usize).saturating_sub(4);
    let items: Vec<ListItem> = if empty {
        vec![ListItem::new("(none)")]
    } else {
        items
            .into_iter()
            .map(|(name, note)| ListItem::new(fit_entry(&name, &note, width)))
            .collect()
    };
    let mut state = ListState::default();
    if !empty {
        state.select(Some(selected));
    }
    let l = List::new(items)
        .block(Block::default().borders(Borders::ALL).title(title))
        .highlight_style(Style::default().add_modifier(Modifier::REVERSED))
        .highlight_symbol("> ");
    f.render_stateful_widget(l, area, &mut state);
}

/// `name  note` in at most `width` characters: the name shortened in the middle where
/// needed (a third of its room for its start, the rest for its end), the note whole, where
/// that leaves the name at least 6 characters; otherwise, and for entries without a note
/// (a job's status and what it does), the line is cut at the end.
fn fit_entry(name: &str, note: &str, width: usize) -> String {
    let line = if note.is_empty() {
        name.to_string()
    } else {
        format!("{name}  {note}")
    };
    let len = |s: &str| s.chars().count();
    if len(&line) <= width {
        return line;
    }
    let room = width.saturating_sub(len(note) + 2);
    let shown = if !note.is_empty() && room >= 6 {
        format!("{}  {note}", shorten_middle(name, room))
    } else {
        line
    };
    shown.chars().take(width).collect()
}

/// `s` in at most `width` characters: where longer, its middle replaced by `…` (a third of the
/// room kept for its start, the rest for its end), or below 6 characters of room cut at the end.
fn shorten_middle(s: &str, width: usize) -> String {
    let chars: Vec<char> = s.chars().collect();
    if chars.len() <= width || width < 6 {
        return s.chars().take(width).collect();
    }
    let tail = (width - 1) * 2 / 3;
    let head = width - 1 - tail;
    let mut out: String = chars[..head].iter().collect();
    out.push('…');
    out.extend(&chars[chars.len() - tail..]);
    out
}

fn detail(f: &mut Frame, area: Rect, title: &str, text: String) {
    f.render_widget(
        Paragraph::new(text)
            .wrap(Wrap { trim: false })
            .block(Block::default().borders(Borders::ALL).title(title)),
        area,
    );
}

fn datasets(f: &mut Frame, app: &App, area: Rect) {
    let (l, r) = split(area);
    let items = app
        .datasets
        .iter()
        .map(|d| {
            let n = |i: usize| {
                d.lines[i]
                    .map(|n| n.to_string())
                    .unwrap_or_else(|| "-".into())
            };
            let recorded = d
                .meta
                .as_ref()
                .is_some_and(|m| m.origin == crate::dataset::Origin::Recorded);
            let mark = if recorded { "recorded " } else { "" };
            (d.name.clone(), format!("{mark}{}/{}/{}", n(0), n(1), n(2)))
        })
        .collect();
    list(
        f,
        l,
        "Datasets (train/val/test)",
        items,
        app.selected[Tab::Datasets],
    );
    let Some(d) = app.selected_dataset() else {
        detail(f, r, "Dataset", "No datasets under runs/datasets/.\nPress g to generate one (the default: two-wire 50 cm, scale 0.02).".into());
        return;
    };
    let mut head = format!("{}\n", d.dir.display());
    match (&d.meta, &d.meta_error) {
        (Some(m), _) => head.push_str(&format!(
            "cable {} ({:?}), {:.1} cm, {:.1} mm{}",
            m.cable,
            m.origin,
            m.length_m * 100.0,
            m.diameter_m * 1000.0,
            m.seed.map(|x| format!(", seed {x}")).unwrap_or_default()
        )),
        (None, Some(e)) => head.push_str(&format!("meta.json: {e}")),
        (None, None) => head.push_str("no meta.json"),
    }
    head.push('\n');
    head.push_str(&recording_line(app));
    let view = match app.dataset_view() {
        Some(Ok(v)) => v,
        Some(Err(e)) => {
            detail(f, r, "Dataset", format!("{head}\n{e}"));
            return;
        }
        None => {
            detail(f, r, "Dataset", head);
            return;
        }
    };
    let rows_needed = view.info.splits.len() as u16 + 5;
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(5),
            Constraint::Length(rows_needed),
            Constraint::Min(0),
        ])
        .split(r);
    detail(f, parts[0], "Dataset", head);
    f.render_widget(
        cable_view::split_table(&view.info, parts[1].width.saturating_sub(2)),
        parts[1],
    );
    if parts[2].height >= 8 && !view.test.is_empty() {
        let k = app.sample.min(view.test.len() - 1);
        let s = &view.test[k];
        let caption = format!(
            "test sample {}/{}: motion L3(s1,s0) {:.2} cm; s0 cyan, s1 green",
            k + 1,
            view.test.len(),
            100.0 * crate::geometry::l3(&s.state_1, &s.state_0)
        );
        cable_view::draw_sample(f, parts[2], &[&s.state_0, &s.state_1], &caption);
    }
}

/// The selection's recording, and the key that opens it.
fn recording_line(app: &App) -> String {
    match app.recording() {
        Some(p) => format!("recording {} (v opens it)", p.display()),
        None => "no recording".into(),
    }
}

fn human_bytes(b: u64) -> String {
    if b >= 1 << 20 {
        format!("{:.1} MB", b as f64 / (1 << 20) as f64)
    } else {
        format!("{:.0} kB", b as f64 / 1024.0)
    }
}

fn checkpoints(f: &mut Frame, app: &App, area: Rect) {
    let (l, r) = split(area);
    let items = app
        .checkpoints
        .iter()
        .map(|c| match &c.manifest {
            Ok(m) => (
                c.name.clone(),
                format!(
                    "{} {:.1}%",
                    m.model.kind().label(),
                    100.0 * m.val.map(|v| v.median_rel).unwrap_or(f64::NAN)
                ),
            ),
            Err(_) => (c.name.clone(), "(unreadable)".into()),
        })
        .collect();
    list(
        f,
        l,
        "Checkpoints (val median)",
        items,
        app.selected[Tab::Checkpoints],
    );
    let Some(c) = app.selected_checkpoint() else {
        detail(
            f,
            r,
            "Checkpoint",
            "No checkpoints under runs/checkpoints/.\nTrain one from the Datasets view (t).".into(),
        );
        return;
    };
    let m = match &c.manifest {
        Err(e) => {
            detail(f, r, "Checkpoint", format!("{}\n{e}", c.dir.display()));
            return;
        }
        Ok(m) => m,
    };
    let text = format!(
        "{}\n{} on {} ({:.1} cm), {}, {}\nepoch {} (best), seed {}, {}; val loss {:.5}, median {:.2} %, mean {:.2} %\n{} parameters, {}; {}",
        c.dir.display(),
        m.model.kind().label(),
        m.dataset.name,
        m.dataset.length_m * 100.0,
        m.representation,
        m.augment,
        m.epoch,
        m.seed,
        m.precision,
        m.val.map(|v| v.loss).unwrap_or(f64::NAN),
        100.0 * m.val.map(|v| v.median_rel).unwrap_or(f64::NAN),
        100.0 * m.val.map(|v| v.mean_rel).unwrap_or(f64::NAN),
        m.weights.parameters,
        human_bytes(c.bytes),
        recording_line(app)
    );
    let chart = c.history.len() >= 2 && r.height >= 20;
    let mut cons = vec![Constraint::Length(6)];
    if chart {
        cons.push(Constraint::Length(9));
    }
    cons.push(Constraint::Min(0));
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints(cons)
        .split(r);
    detail(f, parts[0], "Checkpoint", text);
    if chart {
        cable_view::draw_losses(
            f,
            parts[1],
            &c.history,
            "loss by epoch (train: line, val: dots)",
        );
    }
    let rest = *parts.last().unwrap_or(&r);
    if rest.height < 8 {
        return;
    }
    match app.checkpoint_view() {
        Some(Ok(v)) if !v.samples.is_empty() => {
            let k = app.sample.min(v.samples.len() - 1);
            let (s, p) = (&v.samples[k], &v.predictions[k]);
            let err = crate::geometry::l3(p, &s.state_1);
            let motion = crate::geometry::l3(&s.state_1, &s.state_0);
            let caption = format!(
                "test sample {}/{}: L3 {:.2} cm, relative {:.1} %; s0 cyan, s1 green, predicted red",
                k + 1,
                v.samples.len(),
                100.0 * err,
                100.0 * err / motion
            );
            cable_view::draw_sample(f, rest, &[&s.state_0, &s.state_1, p], &caption);
        }
        Some(Err(e)) => detail(f, rest, "Predictions", e),
        _ => {}
    }
}

fn experiments(f: &mut Frame, app: &App, area: Rect) {
    let (l, r) = split(area);
    let items = app
        .experiments
        .iter()
        .map(|e| {
            let done = e
                .cells
                .iter()
                .filter(|c| c.1 == crate::experiment::CellState::Done)
                .count();
            (e.name.clone(), format!("{done}/{}", e.cells.len()))
        })
        .collect();
    list(
        f,
        l,
        "Experiments (done/cells)",
        items,
        app.selected[Tab::Experiments],
    );
    let Some(e) = app.selected_experiment() else {
        detail(f, r, "Cells", "No sweeps under runs/experiments/.\nPress s to start one (baseline, length, transfer, timing, planning).".into());
        return;
    };
    let mut head = match &e.spec {
        Ok(sp) => format!(
            "{:?} sweep, {} cells{}",
            sp.kind,
            e.cells.len(),
            if e.dir.join("quick").exists() {
                " (quick)"
            } else {
                ""
            }
        ),
        Err(err) => err.clone(),
    };
    if !e.slurm.is_empty() {
        head.push_str("\nsubmitted to Slurm: the scheduler's state in brackets");
    }
    // A baseline's table from its cells as they finish; other sweeps' from their report,
    // as many as leave the cell list a few rows.
    let mains: Vec<(Table, u16)> = match e
        .spec
        .as_ref()
        .ok()
        .and_then(|sp| cable_view::baseline_table(sp, &e.cells).map(|t| (t, sp)))
    {
        Some((t, sp)) => vec![(t, sp.models.len() as u16 + 3)],
        None => e
            .tables
            .iter()
            .map(|t| (cable_view::report_table_widget(t), t.rows.len() as u16 + 3))
            .collect(),
    };
    // The tables that fit whole, leaving the cell list at least six rows; the first one cut
    // to the room when none does.
    let mut room = r.height.saturating_sub(3 + head.lines().count() as u16 + 6);
    let mut shown: Vec<(Table, u16)> = Vec::new();
    for (i, (t, h)) in mains.into_iter().enumerate() {
        if h <= room || i == 0 {
            let h = h.min(room);
            room -= h;
            shown.push((t, h));
        }
    }
    let mut constraints = vec![Constraint::Length(2 + head.lines().count() as u16)];
    constraints.extend(shown.iter().map(|(_, h)| Constraint::Length(*h)));
    constraints.push(Constraint::Min(3));
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints(constraints)
        .split(r);
    detail(f, parts[0], "Sweep", head);
    for (i, (t, _)) in shown.into_iter().enumerate() {
        f.render_widget(t, parts[1 + i]);
    }
    let parts = [parts[0], parts[parts.len() - 1]];
    // The cell column: what the pane leaves beside the three others (borders and spacing off).
    let id_width = (parts[1].width as usize).saturating_sub(2 + 11 + 6 + 6 + 3);
    let rows: Vec<Row> = e
        .cells
        .iter()
        .map(|(id, st, m)| {
            let (a, b) = m
                .map(|(x, y)| (format!("{:.2}", 100.0 * x), format!("{:.2}", 100.0 * y)))
                .unwrap_or(("-".into(), "-".into()));
            let sl = e
                .slurm
                .get(id)
                .filter(|_| *st != crate::experiment::CellState::Done)
                .map(|x| format!(" [{}]", x.to_lowercase()))
                .unwrap_or_default();
            Row::new(vec![
                Cell::from(format!("{st:?}").to_lowercase()),
                Cell::from(a),
                Cell::from(b),
                // Cell ids differ at their end (augmentation, seed): keep it.
                Cell::from(shorten_middle(&format!("{id}{sl}"), id_width)),
            ])
        })
        .collect();
    f.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(11),
                Constraint::Length(6),
                Constraint::Length(6),
                Constraint::Min(10),
            ],
        )
        .header(
            Row::new(vec!["state", "median", "mean", "cell"])
                .style(Style::default().add_modifier(Modifier::BOLD)),
        )
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title("cells: test relative error [%]"),
        ),
        parts[1],
    );
}

fn jobs(f: &mut Frame, app: &App, area: Rect) {
    let (l, r) = split(area);
    let items = app
        .jobs
        .iter()
        .map(|j| {
            let st = match &j.status {
                JobStatus::Running => format!("running {:>3.0}%", 100.0 * j.ratio()),
                JobStatus::Done => "done".into(),
                JobStatus::Failed(_) => "failed".into(),
                JobStatus::Cancelled => "cancelled".into(),
            };
            (format!("[{st}] {}", j.spec.label()), String::new())
        })
        .collect();
    list(f, l, "Jobs", items, app.selected[Tab::Jobs]);
    let Some(j) = app.jobs.get(app.selected[Tab::Jobs]) else {
        detail(f, r, "Job", "No jobs yet. Start one from the Datasets (g, t), Checkpoints (e, t) or Experiments (s) views.".into());
        return;
    };
    let has_chart = j.epochs.len() >= 2 && r.height >= 14;
    let cons = if has_chart {
        vec![
            Constraint::Length(3),
            Constraint::Min(6),
            Constraint::Length(8),
        ]
    } else {
        vec![Constraint::Length(3), Constraint::Min(3)]
    };
    let parts = Layout::default()
        .direction(Direction::Vertical)
        .constraints(cons)
        .split(r);
    let eta = j
        .eta_s()
        .map(|s| format!(", eta {s:.0} s"))
        .unwrap_or_default();
    let label = format!("{}: {}/{}{eta}", j.stage, j.done, j.total);
    f.render_widget(
        Gauge::default()
            .block(Block::default().borders(Borders::ALL).title("Progress"))
            .ratio(j.ratio())
            .label(label)
            .gauge_style(Style::default().fg(Color::Cyan)),
        parts[0],
    );
    let mut text = format!(
        "{:?}\nlog: {}\n",
        j.status,
        j.dir.join("log.jsonl").display()
    );
    if let Some(rrd) = j.spec.rrd() {
        text.push_str(&format!("recording: {}\n", rrd.display()));
    }
    let room = parts[1].height.saturating_sub(2 + 3) as usize;
    for line in j.log.iter().rev().take(room).rev() {
        text.push_str(line);
        text.push('\n');
    }
    detail(f, parts[1], "Log", text);
    if has_chart {
        cable_view::draw_losses(f, parts[2], &j.epochs, "loss (train: line, val: dots)");
    }
}

fn help(f: &mut Frame, app: &App, area: Rect) {
    let w = 64.min(area.width);
    let h = 18.min(area.height);
    let r = Rect {
        x: area.x + (area.width - w) / 2,
        y: area.y + (area.height - h) / 2,
        width: w,
        height: h,
    };
    let mut lines = vec![
        Line::from("dlo: datasets, checkpoints, sweeps and jobs of this runs folder"),
        Line::from(""),
    ];
    for t in Tab::ALL {
        let keys: Vec<String> = t.keys().iter().map(|(k, v)| format!("{k} {v}")).collect();
        lines.push(Line::from(format!("{:<12} {}", t.title(), keys.join(", "))));
    }
    lines.push(Line::from(""));
    for (k, v) in GLOBAL_KEYS {
        lines.push(Line::from(format!("{k:<12} {v}")));
    }
    lines.push(Line::from(format!("runs folder: {}", app.runs.display())));
    lines.push(Line::from("any key closes this help"));
    f.render_widget(Clear, r);
    f.render_widget(
        Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title("Help")),
        r,
    );
}

#[cfg(test)]
mod tests {
    use super::fit_entry;

    /// Entries that fit are untouched; a long name loses its middle, not its end or the note;
    /// no entry is wider than its room.
    #[test]
    fn long_entries_are_shortened_in_the_middle_of_the_name() {
        assert_eq!(fit_entry("two-wire-50", "1/2/3", 30), "two-wire-50  1/2/3");
        let a = fit_entry(
            "equiv-transformer-zero-motion-bf16",
            "Transformer 25.1%",
            28,
        );
        let b = fit_entry("equiv-transformer-zero-motion-f32", "Transformer 25.6%", 28);
        assert_eq!(a.chars().count(), 28, "{a}");
        assert!(a.ends_with("bf16  Transformer 25.1%"), "{a}");
        assert!(b.ends_with("f32  Transformer 25.6%"), "{b}");
        assert!(a.starts_with("eq") && a.contains('…'), "{a}");
        // No room for the name beside the note: cut at the end.
        let c = fit_entry("a-very-long-checkpoint-name", "Transformer 25.1%", 22);
        assert_eq!(c, "a-very-long-checkpoint", "{c}");
        // Without a note, cut at the end.
        let d = fit_entry("[running  50%] train Transformer on two-wire-50", "", 24);
        assert_eq!(d, "[running  50%] train Tra", "{d}");
        assert_eq!(
            super::shorten_middle("mlp-rotmat-end-pose-points-noaug-s0", 18),
            "mlp-ro…ts-noaug-s0"
        );
        assert_eq!(super::shorten_middle("short", 18), "short");
    }
}
