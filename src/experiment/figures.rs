//! Figures as SVG: box plots, grouped bars, and line charts (linear or log axes), with the
//! paper's line styles. Every series is a `<g class="series" data-name="...">` so that tests
//! (and scripts) can find it.

use std::fmt::Write;

const W: f64 = 720.0;
const H: f64 = 420.0;
const L: f64 = 70.0;
const R: f64 = 170.0;
const T: f64 = 40.0;
const B: f64 = 60.0;

const COLORS: [&str; 8] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn header(title: &str, ylabel: &str, xlabel: &str) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12"><rect width="{W}" height="{H}" fill="white"/><text x="{}" y="22" text-anchor="middle" font-size="15">{}</text><text x="16" y="{}" transform="rotate(-90 16 {})" text-anchor="middle">{}</text><text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (L + W - R) / 2.0,
        esc(title),
        (T + H - B) / 2.0,
        (T + H - B) / 2.0,
        esc(ylabel),
        (L + W - R) / 2.0,
        H - 12.0,
        esc(xlabel)
    );
    s
}

/// Nice ticks between `lo` and `hi`.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / 5.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 6.0)
        .unwrap_or(mag * 10.0);
    let mut v = Vec::new();
    let mut t = (lo / step).ceil() * step;
    while t <= hi + 1e-9 * span {
        v.push(t);
        t += step;
    }
    v
}

struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
}

impl Axis {
    fn new(values: impl Iterator<Item = f64>, log: bool, zero: bool) -> Axis {
        let v: Vec<f64> = values
            .filter(|x| x.is_finite() && (!log || *x > 0.0))
            .collect();
        let (mut lo, mut hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(*x), b.max(*x))
            });
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if log {
            (lo, hi) = (
                10f64.powf(lo.log10().floor()),
                10f64.powf(hi.log10().ceil()),
            );
            if hi <= lo {
                hi = lo * 10.0;
            }
        } else {
            if zero {
                lo = lo.min(0.0);
            }
            let pad = (hi - lo).max(1e-9) * 0.05;
            hi += pad;
            if !zero {
                lo -= pad;
            }
        }
        Axis { lo, hi, log }
    }

    fn frac(&self, v: f64) -> f64 {
        if self.log {
            (v.max(1e-300).log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    fn y(&self, v: f64) -> f64 {
        H - B - self.frac(v) * (H - B - T)
    }

    fn x(&self, v: f64) -> f64 {
        L + self.frac(v) * (W - L - R)
    }

    fn ticks(&self) -> Vec<f64> {
        if self.log {
            let (a, b) = (
                self.lo.log10().round() as i32,
                self.hi.log10().round() as i32,
            );
            (a..=b).map(|e| 10f64.powi(e)).collect()
        } else {
            ticks(self.lo, self.hi)
        }
    }
}

fn fmt_tick(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e4 || v.abs() < 1e-2) {
        format!("{v:.0e}")
    } else {
        format!("{}", (v * 1000.0).round() / 1000.0)
    }
}

fn y_axis(s: &mut String, a: &Axis) {
    let _ = write!(
        s,
        r#"<line x1="{L}" y1="{T}" x2="{L}" y2="{}" stroke="black"/>"#,
        H - B
    );
    for t in a.ticks() {
        let y = a.y(t);
        let _ = write!(
            s,
            r##"<line x1="{}" y1="{y}" x2="{}" y2="{y}" stroke="#ddd"/><text x="{}" y="{}" text-anchor="end">{}</text>"##,
            L,
            W - R,
            L - 6.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
}

fn legend(s: &mut String, items: &[(String, &str, &str)]) {
    for (i, (name, color, dash)) in items.iter().enumerate() {
        let y = T + 14.0 + 18.0 * i as f64;
        let _ = write!(
            s,
            r#"<line x1="{}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="3" stroke-dasharray="{dash}"/><text x="{}" y="{}">{}</text>"#,
            W - R + 12.0,
            W - R + 36.0,
            W - R + 42.0,
            y + 4.0,
            esc(name)
        );
    }
}

/// Box plots: for each group (x label), one box per series (e.g. "no augmentation",
/// "zero-motion") of the values (whiskers at the 5th and 95th percentiles).
pub(crate) fn box_plot(
    title: &str,
    ylabel: &str,
    groups: &[String],
    series: &[(String, Vec<Vec<f64>>)],
) -> String {
    // The axis spans the whiskers (5th to 95th percentile) of every box, in the values' own
    // unit: a hard cap (it was 2, for fractions) flattened boxes of percentages to the top.
    let whiskers: Vec<f64> = series
        .iter()
        .flat_map(|(_, g)| g.iter().filter(|v| !v.is_empty()))
        .flat_map(|v| {
            let st = crate::stats::Summary::of(v);
            [st.p5, st.p95]
        })
        .collect();
    let ax = Axis::new(whiskers.into_iter(), false, true);
    let mut s = header(title, ylabel, "");
    y_axis(&mut s, &ax);
    let gw = (W - L - R) / groups.len().max(1) as f64;
    let bw = gw * 0.7 / series.len().max(1) as f64;
    for (gi, g) in groups.iter().enumerate() {
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            L + gw * (gi as f64 + 0.5),
            H - B + 18.0,
            esc(g)
        );
    }
    for (si, (name, per_group)) in series.iter().enumerate() {
        let c = COLORS[si % COLORS.len()];
        let _ = write!(s, r#"<g class="series" data-name="{}">"#, esc(name));
        for (gi, vals) in per_group.iter().enumerate() {
            if vals.is_empty() {
                continue;
            }
            let st = crate::stats::Summary::of(vals);
            let x = L + gw * gi as f64 + gw * 0.15 + bw * si as f64;
            let (y5, y25, y50, y75, y95) = (
                ax.y(st.p5.min(ax.hi)),
                ax.y(st.p25.min(ax.hi)),
                ax.y(st.median.min(ax.hi)),
                ax.y(st.p75.min(ax.hi)),
                ax.y(st.p95.min(ax.hi)),
            );
            let xm = x + bw / 2.0;
            let _ = write!(
                s,
                r#"<line x1="{xm}" y1="{y95}" x2="{xm}" y2="{y5}" stroke="{c}"/><rect class="box" x="{}" y="{y75}" width="{}" height="{}" fill="{c}" fill-opacity="0.35" stroke="{c}"/><line x1="{}" y1="{y50}" x2="{}" y2="{y50}" stroke="black" stroke-width="2"/>"#,
                x + 1.0,
                bw - 2.0,
                (y25 - y75).max(0.5),
                x + 1.0,
                x + bw - 1.0
            );
        }
        s.push_str("</g>");
    }
    let items: Vec<(String, &str, &str)> = series
        .iter()
        .enumerate()
        .map(|(i, (n, _))| (n.clone(), COLORS[i % COLORS.len()], ""))
        .collect();
    legend(&mut s, &items);
    s.push_str("</svg>\n");
    s
}

/// Grouped bars: categories on x, one bar per series.
pub(crate) fn grouped_bars(
    title: &str,
    ylabel: &str,
    categories: &[String],
    series: &[(String, Vec<Option<f64>>)],
) -> String {
    let ax = Axis::new(
        series.iter().flat_map(|(_, v)| v.iter().flatten().copied()),
        false,
        true,
    );
    let mut s = header(title, ylabel, "");
    y_axis(&mut s, &ax);
    let gw = (W - L - R) / categories.len().max(1) as f64;
    let bw = gw * 0.8 / series.len().max(1) as f64;
    for (ci, c) in categories.iter().enumerate() {
        let _ = write!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            L + gw * (ci as f64 + 0.5),
            H - B + 18.0,
            esc(c)
        );
    }
    for (si, (name, vals)) in series.iter().enumerate() {
        let col = COLORS[si % COLORS.len()];
        let _ = write!(s, r#"<g class="series" data-name="{}">"#, esc(name));
        for (ci, v) in vals.iter().enumerate() {
            if let Some(v) = v {
                let x = L + gw * ci as f64 + gw * 0.1 + bw * si as f64;
                let (y0, y1) = (ax.y(0.0f64.max(ax.lo)), ax.y(*v));
                let _ = write!(
                    s,
                    r#"<rect class="bar" x="{x}" y="{}" width="{}" height="{}" fill="{col}"/>"#,
                    y1.min(y0),
                    bw - 2.0,
                    (y0 - y1).abs()
                );
            }
        }
        s.push_str("</g>");
    }
    let items: Vec<(String, &str, &str)> = series
        .iter()
        .enumerate()
        .map(|(i, (n, _))| (n.clone(), COLORS[i % COLORS.len()], ""))
        .collect();
    legend(&mut s, &items);
    s.push_str("</svg>\n");
    s
}

/// A line style: "" solid, "8 4" dashed, "8 3 2 3" dash-dot (the paper's transfer figure).
pub(crate) const SOLID: &str = "";
pub(crate) const DASHED: &str = "8 4";
pub(crate) const DASH_DOT: &str = "8 3 2 3";

/// Line chart of series of `(x, y)` points; each series has a colour index and a dash style.
#[allow(clippy::type_complexity)]
pub fn lines(
    title: &str,
    xlabel: &str,
    ylabel: &str,
    log_x: bool,
    log_y: bool,
    series: &[(String, usize, &str, Vec<(f64, f64)>)],
) -> String {
    let ax = Axis::new(
        series.iter().flat_map(|(_, _, _, p)| p.iter().map(|q| q.0)),
        log_x,
        false,
    );
    let ay = Axis::new(
        series.iter().flat_map(|(_, _, _, p)| p.iter().map(|q| q.1)),
        log_y,
        !log_y,
    );
    let mut s = header(title, ylabel, xlabel);
    y_axis(&mut s, &ay);
    let _ = write!(
        s,
        r#"<line x1="{L}" y1="{}" x2="{}" y2="{}" stroke="black"/>"#,
        H - B,
        W - R,
        H - B
    );
    for t in ax.ticks() {
        let x = ax.x(t);
        let _ = write!(
            s,
            r#"<text x="{x}" y="{}" text-anchor="middle">{}</text>"#,
            H - B + 18.0,
            fmt_tick(t)
        );
    }
    for (name, color, dash, pts) in series {
        let c = COLORS[color % COLORS.len()];
        let path: Vec<String> = pts
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| format!("{:.2},{:.2}", ax.x(*x), ay.y(*y)))
            .collect();
        let _ = write!(
            s,
            r#"<g class="series" data-name="{}"><polyline points="{}" fill="none" stroke="{c}" stroke-width="2" stroke-dasharray="{dash}"/>"#,
            esc(name),
            path.join(" ")
        );
        for p in &path {
            let (x, y) = p.split_once(',').unwrap_or(("0", "0"));
            let _ = write!(s, r#"<circle cx="{x}" cy="{y}" r="3" fill="{c}"/>"#);
        }
        s.push_str("</g>");
    }
    let items: Vec<(String, &str, &str)> = series
        .iter()
        .map(|(n, c, d, _)| (n.clone(), COLORS[c % COLORS.len()], *d))
        .collect();
    legend(&mut s, &items);
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_well_formed_with_their_series() {
        let b = box_plot(
            "t",
            "rel",
            &["MLP".into(), "JacMLP".into()],
            &[
                ("none".into(), vec![vec![0.1, 0.2, 0.3], vec![0.2]]),
                ("aug".into(), vec![vec![0.1], vec![]]),
            ],
        );
        assert!(b.starts_with("<svg") && b.trim_end().ends_with("</svg>"));
        assert_eq!(b.matches(r#"class="series""#).count(), 2);
        assert_eq!(b.matches(r#"class="box""#).count(), 3);
        // Percentages: the median line of a box of 17 % sits where the axis puts 17 (the
        // 0-based y of a tick labelled 17 on the same axis), not clamped to the top.
        let pct: Vec<f64> = (0..101).map(|i| 12.0 + 0.1 * i as f64).collect(); // median 17
        let b = box_plot(
            "t",
            "relative error [%]",
            &["MLP".into()],
            &[("none".into(), vec![pct.clone()])],
        );
        let ax = Axis::new(
            [
                crate::stats::Summary::of(&pct).p5,
                crate::stats::Summary::of(&pct).p95,
            ]
            .into_iter(),
            false,
            true,
        );
        let y17 = ax.y(17.0);
        assert!(
            b.contains(&format!(r#"y1="{y17}" x2="#)),
            "no median line at y = {y17} for 17 %"
        );
        assert!(
            ax.hi > 21.0 && ax.hi < 23.0,
            "the axis ends just above the largest whisker: {}",
            ax.hi
        );
        assert!(y17 > T && y17 < H - B, "17 % is inside the plot");
        let l = lines(
            "t",
            "x",
            "y",
            true,
            true,
            &[("a".into(), 0, DASHED, vec![(1.0, 1.0), (10.0, 5.0)])],
        );
        assert!(l.contains(r#"stroke-dasharray="8 4""#) && l.contains("polyline"));
        let t = ticks(0.0, 1.0);
        assert_eq!(t.len(), 6);
        assert!((t[3] - 0.6).abs() < 1e-12);
    }
}
