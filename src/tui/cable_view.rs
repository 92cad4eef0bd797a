//! Pictures in the terminal: a sample's cables drawn on a braille canvas from the front and
//! from above, the split statistics as a table that fits its pane, and a loss chart.

use ratatui::Frame;
use ratatui::layout::{Constraint, Direction, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::Line as TextLine;
use ratatui::widgets::canvas::{Canvas, Line};
use ratatui::widgets::{Axis, Block, Borders, Cell, Chart, Dataset, GraphType, Row, Table};

use crate::dataset::State;
use crate::dataset::stats::{DatasetInfo, PAPER_TWO_WIRE_50_MOTION_CM};
use crate::progress::EpochReport;

/// A view of the rig frame (the right gripper's): which two axes it shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Projection {
    /// From the front: y to the right, z up.
    Front,
    /// From above: x to the right, y up.
    Top,
}

impl Projection {
    pub fn title(self) -> &'static str {
        match self {
            Projection::Front => "front (y right, z up)",
            Projection::Top => "above (x right, y up)",
        }
    }

    /// The 2-D coordinates of a point [m].
    pub fn of(self, p: &nalgebra::Vector3<f64>) -> (f64, f64) {
        match self {
            Projection::Front => (p.y, p.z),
            Projection::Top => (p.x, p.y),
        }
    }
}

/// The bounds `([left, right], [bottom, top])` of a canvas that shows every point of
/// `states`, with equal spans on both axes (so that shapes are not stretched) and a 10 %
/// margin.
pub fn bounds(states: &[&State], proj: Projection) -> ([f64; 2], [f64; 2]) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in states {
        for p in s.iter() {
            let (x, y) = proj.of(p);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        return ([-0.5, 0.5], [-0.5, 0.5]);
    }
    let half = 0.55 * (x1 - x0).max(y1 - y0).max(1e-3);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    ([cx - half, cx + half], [cy - half, cy + half])
}

/// The cable colours: start, end, prediction.
pub const COLORS: [Color; 3] = [Color::Cyan, Color::Green, Color::Red];

/// One projection of up to three cables (`s_0`, `s_1`, a prediction) as polylines.
pub fn cable_canvas<'a>(
    states: &'a [&'a State],
    proj: Projection,
    title: String,
) -> Canvas<'a, impl Fn(&mut ratatui::widgets::canvas::Context) + 'a> {
    let (xb, yb) = bounds(states, proj);
    Canvas::default()
        .block(Block::default().borders(Borders::ALL).title(title))
        .marker(Marker::Braille)
        .x_bounds(xb)
        .y_bounds(yb)
        .paint(move |ctx| {
            for (s, color) in states.iter().zip(COLORS) {
                for w in s.windows(2) {
                    let (a, b) = (proj.of(&w[0]), proj.of(&w[1]));
                    ctx.draw(&Line::new(a.0, a.1, b.0, b.1, color));
                }
            }
        })
}

/// A sample's cables from the front and from above, side by side (or stacked in a tall,
/// narrow area), with `caption` above them.
pub fn draw_sample(f: &mut Frame, area: Rect, states: &[&State], caption: &str) {
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([Constraint::Length(1), Constraint::Min(3)])
        .split(area);
    f.render_widget(
        ratatui::widgets::Paragraph::new(caption.to_string()),
        rows[0],
    );
    let dir = if rows[1].width >= 2 * rows[1].height {
        Direction::Horizontal
    } else {
        Direction::Vertical
    };
    let parts = Layout::default()
        .direction(dir)
        .constraints([Constraint::Percentage(50), Constraint::Percentage(50)])
        .split(rows[1]);
    for (part, proj) in parts.iter().zip([Projection::Front, Projection::Top]) {
        f.render_widget(cable_canvas(states, proj, proj.title().to_string()), *part);
    }
}

/// The split statistics as a table whose columns fit `width` (the pane's inner width): all
/// percentiles from 74 columns, fewer below. Lengths and motions in cm.
pub fn split_table(info: &DatasetInfo, width: u16) -> Table<'static> {
    // (header, width) of every column, and which to keep at this width.
    let full = width >= 74;
    let medium = width >= 50;
    let mut header: Vec<&str> = vec!["split", "samples"];
    let mut widths: Vec<u16> = vec![6, 7];
    if full {
        header.extend(["len min", "len med", "len max"]);
        widths.extend([7, 7, 7]);
        header.extend(["mot p5", "p25", "median", "p75", "p95"]);
        widths.extend([6, 6, 6, 6, 6]);
    } else if medium {
        header.extend(["len med", "mot p25", "median", "p75", "p95"]);
        widths.extend([7, 7, 6, 6, 6]);
    } else {
        header.extend(["len med", "mot med"]);
        widths.extend([7, 7]);
    }
    let f2 = |v: f64| format!("{v:.2}");
    let mut rows = Vec::new();
    for (name, i) in info
        .splits
        .iter()
        .map(|i| (i.split.name(), i))
        .chain(std::iter::once(("all", &info.all)))
    {
        let c = i.cable_length_m.scaled(100.0);
        let m = &i.motion_cm;
        let mut cells = vec![name.to_string(), i.samples.to_string()];
        if full {
            cells.extend([f2(c.min), f2(c.median), f2(c.max)]);
            cells.extend([f2(m.p5), f2(m.p25), f2(m.median), f2(m.p75), f2(m.p95)]);
        } else if medium {
            cells.extend([f2(c.median), f2(m.p25), f2(m.median), f2(m.p75), f2(m.p95)]);
        } else {
            cells.extend([f2(c.median), f2(m.median)]);
        }
        rows.push(Row::new(cells));
    }
    let p = PAPER_TWO_WIRE_50_MOTION_CM;
    let mut paper = vec!["paper".to_string(), "6200".to_string()];
    if full {
        paper.extend(["-".into(), "-".into(), "-".into()]);
        paper.extend(p.iter().map(|v| f2(*v)));
    } else if medium {
        paper.push("-".into());
        paper.extend(p[1..].iter().map(|v| f2(*v)));
    } else {
        paper.extend(["-".into(), f2(p[2])]);
    }
    rows.push(Row::new(paper).style(Style::default().add_modifier(Modifier::DIM)));
    let title = if medium {
        "length, motion L3(s1,s0) [cm]; paper: real two-wire 50"
    } else {
        "splits [cm]"
    };
    Table::new(
        rows,
        widths
            .into_iter()
            .map(Constraint::Length)
            .collect::<Vec<_>>(),
    )
    .header(
        Row::new(header.into_iter().map(Cell::from).collect::<Vec<_>>())
            .style(Style::default().add_modifier(Modifier::BOLD)),
    )
    .column_spacing(1)
    .block(Block::default().borders(Borders::ALL).title(title))
}

/// A baseline sweep's main table: per model, the test median over the done seeds without and
/// with the zero-motion augmentation, next to the paper's. `None` for other sweeps, or when
/// no cell is done.
pub fn baseline_table(
    spec: &crate::experiment::ExperimentSpec,
    cells: &[crate::tui::app::CellRow],
) -> Option<Table<'static>> {
    use crate::experiment::{CellWork, Kind};
    use crate::train::Augment;
    if spec.kind != Kind::Baseline {
        return None;
    }
    let done: std::collections::HashMap<&str, f64> = cells
        .iter()
        .filter_map(|(id, _, m)| m.map(|(median, _)| (id.as_str(), median)))
        .collect();
    if done.is_empty() {
        return None;
    }
    // (model, augmentation) -> medians of the done seeds, in the sweep's order.
    let mut order: Vec<crate::model::ModelKind> = Vec::new();
    let mut by: std::collections::HashMap<(crate::model::ModelKind, bool), Vec<f64>> =
        Default::default();
    for c in spec.cells() {
        if let CellWork::Train { model, augment, .. } = c.work {
            if !order.contains(&model) {
                order.push(model);
            }
            if let Some(m) = done.get(c.id.as_str()) {
                by.entry((model, augment == Augment::ZeroMotion))
                    .or_default()
                    .push(100.0 * m);
            }
        }
    }
    let cell = |v: Option<&Vec<f64>>, paper: Option<f64>| {
        let ours = match v {
            Some(v) if !v.is_empty() => {
                format!(
                    "{:.2} ({})",
                    v.iter().sum::<f64>() / v.len() as f64,
                    v.len()
                )
            }
            _ => "-".into(),
        };
        match paper {
            Some(p) => format!("{ours}/{p:.2}"),
            None => ours,
        }
    };
    let rows: Vec<Row> = order
        .iter()
        .map(|&m| {
            let paper = crate::experiment::paper::baseline(m);
            Row::new(vec![
                m.label().to_string(),
                cell(by.get(&(m, false)), paper.map(|p| p.0.0)),
                cell(by.get(&(m, true)), paper.map(|p| p.1.0)),
            ])
        })
        .collect();
    Some(
        Table::new(
            rows,
            // "Transformer" and "21.29 (2)/19.13": the three fit a pane 43 wide (80 columns).
            [
                Constraint::Length(11),
                Constraint::Min(15),
                Constraint::Min(15),
            ],
        )
        .header(
            Row::new(vec!["model", "none", "zero-motion"])
                .style(Style::default().add_modifier(Modifier::BOLD)),
        )
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title("test median [%] (seeds)/paper"),
        ),
    )
}

pub use crate::experiment::report::ReportTable;

/// A report table (`report.json`) as a widget, without markdown's inline-code marks: each
/// column as wide as its widest entry (at most 28), so that a pane too narrow cuts the last
/// columns instead of wrapping rows.
pub fn report_table_widget(t: &ReportTable) -> Table<'static> {
    let plain = |v: &[String]| -> Vec<String> { v.iter().map(|c| c.replace('`', "")).collect() };
    let t = ReportTable {
        title: t.title.replace('`', ""),
        header: plain(&t.header),
        rows: t.rows.iter().map(|r| plain(r)).collect(),
    };
    let n = t.header.len();
    let widths: Vec<Constraint> = (0..n)
        .map(|c| {
            let w = std::iter::once(&t.header)
                .chain(&t.rows)
                .filter_map(|r| r.get(c))
                .map(|s| s.chars().count())
                .max()
                .unwrap_or(1);
            Constraint::Length(w.clamp(1, 28) as u16)
        })
        .collect();
    Table::new(
        t.rows
            .iter()
            .map(|r| Row::new(r.clone()))
            .collect::<Vec<_>>(),
        widths,
    )
    .header(Row::new(t.header.clone()).style(Style::default().add_modifier(Modifier::BOLD)))
    .column_spacing(1)
    .block(
        Block::default()
            .borders(Borders::ALL)
            .title(if t.title.contains("paper") {
                t.title.clone()
            } else {
                format!("{}; the paper's in parentheses", t.title)
            }),
    )
}

/// Train and validation loss over the epochs of a history.
pub fn draw_losses(f: &mut Frame, area: Rect, epochs: &[EpochReport], title: &str) {
    let train: Vec<(f64, f64)> = epochs
        .iter()
        .map(|e| (e.epoch as f64, e.train_loss))
        .collect();
    let val: Vec<(f64, f64)> = epochs
        .iter()
        .map(|e| (e.epoch as f64, e.val_loss))
        .collect();
    let ymax = train.iter().chain(&val).map(|p| p.1).fold(0.0f64, f64::max) * 1.1;
    let xmax = epochs.last().map(|e| e.epoch).unwrap_or(2).max(2) as f64;
    let ds = vec![
        Dataset::default()
            .name("train")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Yellow))
            .data(&train),
        Dataset::default()
            .name("val")
            .marker(Marker::Dot)
            .graph_type(GraphType::Line)
            .style(Style::default().fg(Color::Green))
            .data(&val),
    ];
    let chart = Chart::new(ds)
        .block(
            Block::default()
                .borders(Borders::ALL)
                .title(title.to_string()),
        )
        .x_axis(Axis::default().bounds([1.0, xmax]).labels(vec![
            TextLine::from("1"),
            TextLine::from(format!("{xmax:.0}")),
        ]))
        .y_axis(Axis::default().bounds([0.0, ymax.max(1e-9)]).labels(vec![
            TextLine::from("0"),
            TextLine::from(format!("{ymax:.3}")),
        ]));
    f.render_widget(chart, area);
}

#[cfg(test)]
mod tests {
    use super::*;

    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    /// A cable whose points are known: a straight line from (0, -0.2, -0.1) to (0, 0.2, 0.1)
    /// in the rig frame, drawn from the front on a 22 x 12 canvas (20 x 10 inside its
    /// border, so 40 x 40 braille dots). Its ends land in the cells the bounds put them in.
    #[test]
    fn a_known_cable_lands_in_its_cells() {
        let s: State = std::array::from_fn(|i| {
            let t = i as f64 / 63.0;
            nalgebra::Vector3::new(0.0, -0.2 + 0.4 * t, -0.1 + 0.2 * t)
        });
        let states = [&s];
        let (xb, yb) = bounds(&states, Projection::Front);
        // Equal spans, 10 % margin around the larger one (0.4 m in y).
        assert!((xb[1] - xb[0] - 0.44).abs() < 1e-12 && (yb[1] - yb[0] - 0.44).abs() < 1e-12);
        let mut t = Terminal::new(TestBackend::new(22, 12)).unwrap();
        t.draw(|f| {
            f.render_widget(
                cable_canvas(&states, Projection::Front, String::new()),
                f.area(),
            )
        })
        .unwrap();
        let buf = t.backend().buffer().clone();
        // The cell of a point: dots (40 x 40) over the bounds, two dots a cell across and
        // four down, offset by the border.
        let cell = |y: f64, z: f64| {
            let dx = ((y - xb[0]) * 39.0 / (xb[1] - xb[0])).round() as u16;
            let dy = ((yb[1] - z) * 39.0 / (yb[1] - yb[0])).round() as u16;
            (1 + dx / 2, 1 + dy / 4)
        };
        let blank = |(x, y): (u16, u16)| {
            let sym = buf[(x, y)].symbol();
            sym == " " || sym == "\u{2800}"
        };
        // Every vertex of the polyline is painted (segments start and end on them).
        for p in &s {
            let c = cell(p.y, p.z);
            assert!(!blank(c), "({}, {}) at {c:?}", p.y, p.z);
        }
        // The left end is bottom left, the right end top right; far corners stay empty.
        assert!(cell(-0.2, -0.1).0 < 5 && cell(-0.2, -0.1).1 > 7);
        assert!(cell(0.2, 0.1).0 > 16 && cell(0.2, 0.1).1 < 4);
        assert!(blank((2, 2)) && blank((19, 9)));
    }
}
