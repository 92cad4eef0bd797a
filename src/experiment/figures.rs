//! The sweeps' figures, drawn with plotters: each one as SVG and as a PNG twin of the same
//! drawing. Two kinds: box plots of per-sample distributions (the baseline) and panels of
//! lines on linear or log axes (length generalisation, transfer, timing), with a legend
//! beside the panels so that it never covers a line.
//!
//! Text needs a TrueType font: `DLO_FONT` (a `.ttf` path), else the one `fc-match` names for
//! sans-serif, else DejaVu Sans or Liberation Sans where Linux distributions install them.
//! Without one the figures are not drawn and the caller says so ([`FigureError::NoFont`]).

use std::path::PathBuf;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

const COLORS: [RGBColor; 8] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
    RGBColor(0xe3, 0x77, 0xc2),
    RGBColor(0x7f, 0x7f, 0x7f),
];
const FONT: &str = "sans-serif";
/// Pixels of a panel (lines) and of the plot of a box figure.
const PANEL: (u32, u32) = (460, 340);
const TITLE_BAND: u32 = 44;

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dash {
    Solid,
    Dashed,
    Dotted,
}

/// One line of a panel: a colour index, a dash style and its `(x, y)` points.
#[derive(Debug, Clone)]
pub(crate) struct Line {
    pub name: String,
    pub color: usize,
    pub dash: Dash,
    pub points: Vec<(f64, f64)>,
}

/// One panel of a line figure.
#[derive(Debug, Clone)]
pub(crate) struct Panel {
    pub title: String,
    pub lines: Vec<Line>,
}

/// A figure to draw.
#[derive(Debug, Clone)]
pub(crate) enum Figure {
    /// For each group (x), one box per series of its values: the box from the 25th to the
    /// 75th percentile, the median as a black bar, whiskers at the 5th and 95th.
    Boxes {
        title: String,
        y_label: String,
        groups: Vec<String>,
        series: Vec<(String, Vec<Vec<f64>>)>,
    },
    /// Panels of lines sharing their axes' labels and scales (each panel its own ranges).
    Lines {
        title: String,
        x_label: String,
        y_label: String,
        log_x: bool,
        log_y: bool,
        panels: Vec<Panel>,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(
        "no TrueType font for the figures' text (tried {0}): install one (Debian: fonts-dejavu-core) or set DLO_FONT=/path/to/font.ttf"
    )]
    NoFont(String),
    #[error("drawing the figure: {0}")]
    Draw(String),
    #[error("encoding the PNG: {0}")]
    Png(String),
}

/// The font's path, found and registered once for the process.
fn font() -> Result<&'static PathBuf, FigureError> {
    static FONT_FILE: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    FONT_FILE
        .get_or_init(|| {
            let mut tried = Vec::new();
            for path in font_candidates() {
                tried.push(path.display().to_string());
                let Ok(bytes) = std::fs::read(&path) else {
                    continue;
                };
                // plotters keeps fonts for the process's lifetime.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_ok() {
                    return Ok(path);
                }
            }
            Err(tried.join(", "))
        })
        .as_ref()
        .map_err(|t| FigureError::NoFont(t.clone()))
}

fn font_candidates() -> Vec<PathBuf> {
    let mut v = Vec::new();
    if let Some(p) = std::env::var_os("DLO_FONT") {
        v.push(PathBuf::from(p));
    }
    if let Ok(o) = std::process::Command::new("fc-match")
        .args(["--format=%{file}", "sans-serif:style=Regular"])
        .output()
    {
        let f = String::from_utf8_lossy(&o.stdout).trim().to_string();
        if o.status.success() && (f.ends_with(".ttf") || f.ends_with(".otf")) {
            v.push(PathBuf::from(f));
        }
    }
    for p in [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
        "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
        "/Library/Fonts/Arial.ttf",
        "/System/Library/Fonts/Supplemental/Arial.ttf",
    ] {
        v.push(PathBuf::from(p));
    }
    v
}

/// The figure as SVG text and as PNG bytes (the same drawing).
pub(crate) fn render(fig: &Figure) -> Result<(String, Vec<u8>), FigureError> {
    font()?;
    let size = fig.size();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        fig.draw(&root)?;
        root.present().map_err(draw_err)?;
    }
    let mut rgb = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        fig.draw(&root)?;
        root.present().map_err(draw_err)?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, size.0, size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| FigureError::Png(e.to_string()))?;
        w.write_image_data(&rgb)
            .map_err(|e| FigureError::Png(e.to_string()))?;
    }
    Ok((svg, png_bytes))
}

fn draw_err(e: impl std::fmt::Display) -> FigureError {
    FigureError::Draw(e.to_string())
}

/// The legend's entries: (name, colour, dash), each name once, in order of appearance.
fn legend_entries(fig: &Figure) -> Vec<(String, usize, Option<Dash>)> {
    let mut out: Vec<(String, usize, Option<Dash>)> = Vec::new();
    match fig {
        Figure::Boxes { series, .. } => {
            for (i, (n, _)) in series.iter().enumerate() {
                out.push((n.clone(), i, None));
            }
        }
        Figure::Lines { panels, .. } => {
            for l in panels.iter().flat_map(|p| &p.lines) {
                if !out.iter().any(|e| e.0 == l.name) {
                    out.push((l.name.clone(), l.color, Some(l.dash)));
                }
            }
        }
    }
    out
}

/// The legend column's width for its longest name (at most 9 px per character at the
/// legend's size).
fn legend_width(fig: &Figure) -> u32 {
    let chars = legend_entries(fig)
        .iter()
        .map(|e| e.0.chars().count())
        .max()
        .unwrap_or(0);
    (60 + chars * 9) as u32
}

impl Figure {
    fn grid(&self) -> (u32, u32) {
        match self {
            Figure::Boxes { groups, .. } => ((groups.len() as u32).max(2).div_ceil(2), 1),
            Figure::Lines { panels, .. } => {
                let n = panels.len().max(1) as u32;
                let cols = n.min(2);
                (cols, n.div_ceil(cols))
            }
        }
    }

    fn size(&self) -> (u32, u32) {
        let (cols, rows) = self.grid();
        (
            cols * PANEL.0 + legend_width(self),
            TITLE_BAND + rows * PANEL.1,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), FigureError> {
        root.fill(&WHITE).map_err(draw_err)?;
        let (title, legend) = match self {
            Figure::Boxes { title, .. } | Figure::Lines { title, .. } => {
                (title, legend_width(self))
            }
        };
        let (w, _) = root.dim_in_pixel();
        let (top, body) = root.split_vertically(TITLE_BAND);
        top.titled(title, (FONT, 26)).map_err(draw_err)?;
        let (plots, side) = body.split_horizontally(w - legend);
        draw_legend(&side, &legend_entries(self))?;
        match self {
            Figure::Boxes {
                y_label,
                groups,
                series,
                ..
            } => draw_boxes(&plots, y_label, groups, series),
            Figure::Lines {
                x_label,
                y_label,
                log_x,
                log_y,
                panels,
                ..
            } => {
                let (cols, rows) = self.grid();
                let areas = plots.split_evenly((rows as usize, cols as usize));
                for (area, panel) in areas.iter().zip(panels) {
                    draw_panel(area, panel, x_label, y_label, *log_x, *log_y)?;
                }
                Ok(())
            }
        }
    }
}

fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, usize, Option<Dash>)],
) -> Result<(), FigureError> {
    let style = TextStyle::from((FONT, 17).into_font()).color(&BLACK);
    for (i, (name, c, dash)) in entries.iter().enumerate() {
        let y = 30 + 24 * i as i32;
        let col = color(*c);
        match dash {
            None => area
                .draw(&Rectangle::new(
                    [(10, y - 7), (38, y + 7)],
                    col.mix(0.45).filled(),
                ))
                .map_err(draw_err)?,
            Some(d) => {
                for (a, b) in dash_segments(*d, 10, 38) {
                    area.draw(&PathElement::new(vec![(a, y), (b, y)], col.stroke_width(3)))
                        .map_err(draw_err)?;
                }
            }
        }
        area.draw(&Text::new(name.clone(), (46, y - 8), style.clone()))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// The pieces `[a, b)` of a horizontal stroke from `x0` to `x1` in a dash style.
fn dash_segments(d: Dash, x0: i32, x1: i32) -> Vec<(i32, i32)> {
    let (on, off) = match d {
        Dash::Solid => return vec![(x0, x1)],
        Dash::Dashed => (8, 4),
        Dash::Dotted => (3, 3),
    };
    let mut v = Vec::new();
    let mut x = x0;
    while x < x1 {
        v.push((x, (x + on).min(x1)));
        x += on + off;
    }
    v
}

/// A range covering `values` with a margin (from 0 when `zero`), or decades on a log axis.
fn span(values: impl Iterator<Item = f64>, log: bool, zero: bool) -> (f64, f64) {
    let v: Vec<f64> = values
        .filter(|x| x.is_finite() && (!log || *x > 0.0))
        .collect();
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(*x), b.max(*x))
        });
    if !lo.is_finite() {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        // Whole decades, a little wider so that the end points keep their ticks and markers
        // off the frame.
        let (a, b) = (lo.log10().floor(), hi.log10().ceil());
        let b = if b > a { b } else { a + 1.0 };
        (10f64.powf(a) * 0.75, 10f64.powf(b) * 1.33)
    } else {
        let lo = if zero { lo.min(0.0) } else { lo };
        let pad = (hi - lo).max(1e-9) * 0.08;
        (if zero { lo } else { lo - pad }, hi + pad)
    }
}

fn draw_boxes<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<Vec<f64>>)],
) -> Result<(), FigureError> {
    let stats: Vec<Vec<Option<crate::stats::Summary>>> = series
        .iter()
        .map(|(_, g)| {
            g.iter()
                .map(|v| (!v.is_empty()).then(|| crate::stats::Summary::of(v)))
                .collect()
        })
        .collect();
    let (lo, hi) = box_range(&stats);
    let n = groups.len().max(1);
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), lo..hi)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|v| {
            let i = v.round();
            if (v - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < groups.len() {
                groups[i as usize].clone()
            } else {
                String::new()
            }
        })
        .y_desc(y_label)
        .y_label_formatter(&|v| tick(*v))
        .light_line_style(WHITE.mix(0.0))
        .label_style((FONT, 17))
        .axis_desc_style((FONT, 18))
        .draw()
        .map_err(draw_err)?;
    let width = 0.7 / series.len().max(1) as f64;
    for (si, per_group) in stats.iter().enumerate() {
        let c = color(si);
        for (gi, st) in per_group.iter().enumerate() {
            let Some(st) = st else { continue };
            let x0 = gi as f64 - 0.35 + width * si as f64 + 0.1 * width;
            let x1 = x0 + 0.8 * width;
            let xm = (x0 + x1) / 2.0;
            chart
                .draw_series([
                    PathElement::new(vec![(xm, st.p5), (xm, st.p95)], c.stroke_width(2)),
                    PathElement::new(
                        vec![(xm - 0.2 * width, st.p5), (xm + 0.2 * width, st.p5)],
                        c.stroke_width(2),
                    ),
                    PathElement::new(
                        vec![(xm - 0.2 * width, st.p95), (xm + 0.2 * width, st.p95)],
                        c.stroke_width(2),
                    ),
                ])
                .map_err(draw_err)?;
            chart
                .draw_series([
                    Rectangle::new([(x0, st.p25), (x1, st.p75)], c.mix(0.45).filled()),
                    Rectangle::new([(x0, st.p25), (x1, st.p75)], c.stroke_width(2)),
                ])
                .map_err(draw_err)?;
            chart
                .draw_series([PathElement::new(
                    vec![(x0, st.median), (x1, st.median)],
                    BLACK.stroke_width(3),
                )])
                .map_err(draw_err)?;
        }
    }
    Ok(())
}

/// The y range of box plots: from 0 to just above the largest whisker.
pub(crate) fn box_range(stats: &[Vec<Option<crate::stats::Summary>>]) -> (f64, f64) {
    span(
        stats.iter().flatten().flatten().flat_map(|s| [s.p5, s.p95]),
        false,
        true,
    )
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x_label: &str,
    y_label: &str,
    log_x: bool,
    log_y: bool,
) -> Result<(), FigureError> {
    let pts = || panel.lines.iter().flat_map(|l| l.points.iter());
    let (x0, x1) = span(pts().map(|p| p.0), log_x, false);
    let (y0, y1) = span(pts().map(|p| p.1), log_y, !log_y);
    match (log_x, log_y) {
        (false, false) => lines_on(area, panel, x_label, y_label, x0..x1, y0..y1),
        (true, false) => lines_on(area, panel, x_label, y_label, (x0..x1).log_scale(), y0..y1),
        (false, true) => lines_on(area, panel, x_label, y_label, x0..x1, (y0..y1).log_scale()),
        (true, true) => lines_on(
            area,
            panel,
            x_label,
            y_label,
            (x0..x1).log_scale(),
            (y0..y1).log_scale(),
        ),
    }
}

fn lines_on<DB, X, Y>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    x_label: &str,
    y_label: &str,
    x: X,
    y: Y,
) -> Result<(), FigureError>
where
    DB: DrawingBackend,
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FONT, 21))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x, y)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_labels(8)
        .y_labels(8)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 17))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(draw_err)?;
    for l in &panel.lines {
        let c = color(l.color);
        let pts: Vec<(f64, f64)> = l
            .points
            .iter()
            .copied()
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .collect();
        let style = c.stroke_width(2);
        match l.dash {
            Dash::Solid => chart
                .draw_series(LineSeries::new(pts.clone(), style))
                .map(|_| ()),
            Dash::Dashed => chart
                .draw_series(DashedLineSeries::new(pts.clone(), 9, 5, style))
                .map(|_| ()),
            Dash::Dotted => chart
                .draw_series(DashedLineSeries::new(pts.clone(), 3, 4, style))
                .map(|_| ()),
        }
        .map_err(draw_err)?;
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// A tick label: no trailing zeros, powers of ten as plain numbers.
fn tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.0e}");
    }
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The text of every `<text>` element of an SVG, trimmed.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..t.find("</text>")?];
                Some(body.trim().replace("&apos;", "'").replace("&amp;", "&"))
            })
            .collect()
    }

    fn pixel(png_bytes: &[u8], x: u32, y: u32) -> [u8; 3] {
        let dec = png::Decoder::new(std::io::Cursor::new(png_bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        let i = ((y * info.width + x) * 3) as usize;
        [buf[i], buf[i + 1], buf[i + 2]]
    }

    #[test]
    fn box_figures_span_their_values_and_draw_both_twins() {
        // Percentages: a box of 12-22 % lies inside an axis from 0 to just above its
        // whisker, not clamped to a cap made for fractions.
        let pct: Vec<f64> = (0..101).map(|i| 12.0 + 0.1 * i as f64).collect();
        let st = crate::stats::Summary::of(&pct);
        let (lo, hi) = box_range(&[vec![Some(st)]]);
        assert_eq!(lo, 0.0);
        assert!(hi > st.p95 && hi < 24.0, "{hi}");
        let fig = Figure::Boxes {
            title: "Relative error".into(),
            y_label: "relative error [%]".into(),
            groups: vec!["MLP".into(), "JacMLP".into()],
            series: vec![
                ("no augmentation".into(), vec![pct.clone(), pct.clone()]),
                ("zero-motion augmentation".into(), vec![pct, vec![]]),
            ],
        };
        let (svg, png_bytes) = render(&fig).expect("scripts/test installs fonts-dejavu-core");
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        for t in [
            "no augmentation",
            "zero-motion augmentation",
            "MLP",
            "JacMLP",
            "relative error [%]",
        ] {
            assert!(texts(&svg).iter().any(|x| x == t), "{t} missing");
        }
        let (w, h) = fig.size();
        assert_eq!(&png_bytes[1..4], b"PNG");
        assert_eq!(pixel(&png_bytes, w - 1, h - 1), [255, 255, 255]);
        // The legend's first swatch is the first series' colour, half transparent on white.
        let [r, g, b] = pixel(&png_bytes, w - legend_width(&fig) + 24, TITLE_BAND + 30);
        assert!(b > r && b > g, "a blue swatch: {r} {g} {b}");
    }

    #[test]
    fn line_panels_lay_out_in_two_columns_with_the_legend_beside() {
        let line = |name: &str, c, dash| Line {
            name: name.into(),
            color: c,
            dash,
            points: vec![(0.1, 40.0), (1.0, 30.0), (100.0, 20.0)],
        };
        let panel = |t: &str| Panel {
            title: t.into(),
            lines: vec![
                line("MLP scratch", 0, Dash::Solid),
                line("MLP pretrained", 0, Dash::Dashed),
                line("MLP only two-wire-50", 0, Dash::Dotted),
            ],
        };
        let fig = Figure::Lines {
            title: "Transfer".into(),
            x_label: "share of the target's training data [%]".into(),
            y_label: "median relative error [%]".into(),
            log_x: true,
            log_y: false,
            panels: vec![panel("solar-50"), panel("braided-50"), panel("x")],
        };
        assert_eq!(fig.grid(), (2, 2));
        assert_eq!(legend_entries(&fig).len(), 3, "each name once");
        let (svg, _) = render(&fig).expect("scripts/test installs fonts-dejavu-core");
        for t in [
            "solar-50",
            "braided-50",
            "MLP only two-wire-50",
            "100",
            "0.1",
        ] {
            assert!(texts(&svg).iter().any(|x| x == t), "{t} missing");
        }
        let (a, b) = span([0.1, 100.0].into_iter(), true, false);
        assert!(a < 0.1 && a > 0.05 && b > 100.0 && b < 200.0, "{a} {b}");
        assert_eq!(dash_segments(Dash::Dashed, 0, 20), vec![(0, 8), (12, 20)]);
        assert_eq!(tick(0.1), "0.1");
        assert_eq!(tick(45.0), "45");
    }
}
