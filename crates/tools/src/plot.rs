//! A tiny SVG chart writer for the `cnrtk eval` figures: line and scatter
//! series on linear axes with "nice" 1-2-5 ticks, axis labels, a title and
//! a legend. No dependency; the output is a standalone SVG 1.1 document
//! (W3C SVG 1.1, §8 paths, §10 text) that a browser opens as it is.
//!
//! Every series is drawn as exactly one `<path>` element (a polyline for
//! [`Style::Line`], zero-length round-capped segments — dots — for
//! [`Style::Scatter`]); axes, ticks and legend swatches use `<line>` and
//! `<rect>`, so a reader can find each series by its `<path>`. Non-finite
//! points are left out; a [`Style::Line`] series breaks at them.

use std::fmt::Write as _;

/// Chart size in SVG user units (pixels).
pub const WIDTH: f64 = 900.0;
/// Chart height.
pub const HEIGHT: f64 = 500.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 60.0;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Points joined in order.
    Line,
    /// One dot per point.
    Scatter,
}

/// One data series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// `(x, y)` in data units.
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    /// Any SVG colour (`"#1b9e77"`, `"red"`); `None` picks from a palette.
    pub color: Option<String>,
}

impl Series {
    /// A line series with a palette colour.
    pub fn line(name: &str, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.to_string(),
            points,
            style: Style::Line,
            color: None,
        }
    }

    /// A scatter series with a palette colour.
    pub fn scatter(name: &str, points: Vec<(f64, f64)>) -> Series {
        Series {
            style: Style::Scatter,
            ..Series::line(name, points)
        }
    }

    /// The same series in `color`.
    pub fn with_color(mut self, color: &str) -> Series {
        self.color = Some(color.to_string());
        self
    }
}

const PALETTE: [&str; 8] = [
    "#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666",
];

/// Escapes text for XML content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\t' && c != '\n' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// Tick positions covering `[lo, hi]`: about `target` steps of 1, 2 or 5
/// times a power of ten.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// The data range of the finite values, padded when empty or flat.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * lo.abs().max(1.0) {
        let pad = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return (lo - pad, hi + pad);
    }
    (lo, hi)
}

/// Widens `(lo, hi)` to the enclosing ticks.
fn snap(lo: f64, hi: f64) -> (f64, f64) {
    let t = nice_ticks(lo, hi, 6);
    let step = match t.as_slice() {
        [a, b, ..] => b - a,
        _ => return (lo, hi),
    };
    ((lo / step).floor() * step, (hi / step).ceil() * step)
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// An SVG document: the series on linear axes scaled to their data, with
/// ticks, labels, the title on top and a legend in the upper right corner.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series]) -> String {
    let pts = || series.iter().flat_map(|s| s.points.iter());
    let (x0, x1) = range(pts().filter(|p| p.1.is_finite()).map(|p| p.0));
    let (y0, y1) = range(pts().filter(|p| p.0.is_finite()).map(|p| p.1));
    let (x0, x1) = snap(x0, x1);
    let (y0, y1) = snap(y0, y1);
    let (pw, ph) = (WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM);
    let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;

    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<?xml version="1.0" encoding="UTF-8"?>
<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(
        o,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{HEIGHT}" fill="white"/>"#
    );
    let _ = writeln!(
        o,
        r#"<text x="{:.1}" y="24" text-anchor="middle" font-size="16">{}</text>"#,
        WIDTH / 2.0,
        escape(title)
    );
    // Grid, ticks and tick labels.
    let xt = nice_ticks(x0, x1, 8);
    let xstep = xt.get(1).zip(xt.first()).map_or(1.0, |(b, a)| b - a);
    for x in &xt {
        let px = sx(*x);
        let _ = writeln!(
            o,
            r##"<line x1="{px:.2}" y1="{TOP:.2}" x2="{px:.2}" y2="{:.2}" stroke="#e0e0e0"/>"##,
            TOP + ph
        );
        let _ = writeln!(
            o,
            r#"<text x="{px:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
            TOP + ph + 18.0,
            fmt_tick(*x, xstep)
        );
    }
    let yt = nice_ticks(y0, y1, 6);
    let ystep = yt.get(1).zip(yt.first()).map_or(1.0, |(b, a)| b - a);
    for y in &yt {
        let py = sy(*y);
        let _ = writeln!(
            o,
            r##"<line x1="{LEFT:.2}" y1="{py:.2}" x2="{:.2}" y2="{py:.2}" stroke="#e0e0e0"/>"##,
            LEFT + pw
        );
        let _ = writeln!(
            o,
            r#"<text x="{:.2}" y="{:.2}" text-anchor="end">{}</text>"#,
            LEFT - 6.0,
            py + 4.0,
            fmt_tick(*y, ystep)
        );
    }
    // Axes frame and labels.
    let _ = writeln!(
        o,
        r#"<rect x="{LEFT:.2}" y="{TOP:.2}" width="{pw:.2}" height="{ph:.2}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        o,
        r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
        LEFT + pw / 2.0,
        HEIGHT - 16.0,
        escape(x_label)
    );
    let _ = writeln!(
        o,
        r#"<text x="18" y="{0:.2}" text-anchor="middle" transform="rotate(-90 18 {0:.2})">{1}</text>"#,
        TOP + ph / 2.0,
        escape(y_label)
    );
    // Series: one path each.
    for (i, s) in series.iter().enumerate() {
        let color = s
            .color
            .clone()
            .unwrap_or_else(|| PALETTE[i % PALETTE.len()].to_string());
        let mut d = String::new();
        let mut pen_down = false;
        for &(x, y) in &s.points {
            if !x.is_finite() || !y.is_finite() {
                pen_down = false;
                continue;
            }
            let (px, py) = (sx(x), sy(y));
            match s.style {
                Style::Line => {
                    let cmd = if pen_down { 'L' } else { 'M' };
                    let _ = write!(d, "{cmd}{px:.2} {py:.2} ");
                    pen_down = true;
                }
                Style::Scatter => {
                    let _ = write!(d, "M{px:.2} {py:.2} h0 ");
                }
            }
        }
        let (width, cap) = match s.style {
            Style::Line => (1.5, "butt"),
            Style::Scatter => (4.0, "round"),
        };
        let _ = writeln!(
            o,
            r#"<path d="{}" fill="none" stroke="{}" stroke-width="{width}" stroke-linecap="{cap}" stroke-linejoin="round"><title>{}</title></path>"#,
            d.trim_end(),
            escape(&color),
            escape(&s.name)
        );
    }
    // Legend.
    for (i, s) in series.iter().enumerate() {
        let color = s
            .color
            .clone()
            .unwrap_or_else(|| PALETTE[i % PALETTE.len()].to_string());
        let y = TOP + 14.0 + 18.0 * i as f64;
        let x = LEFT + pw - 170.0;
        let _ = writeln!(
            o,
            r#"<rect x="{x:.2}" y="{:.2}" width="14" height="10" fill="{}"/>"#,
            y - 9.0,
            escape(&color)
        );
        let _ = writeln!(
            o,
            r#"<text x="{:.2}" y="{y:.2}">{}</text>"#,
            x + 20.0,
            escape(&s.name)
        );
    }
    o.push_str("</svg>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_step_by_one_two_or_five() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        let t = nice_ticks(-0.13, 0.41, 6);
        assert!((t[1] - t[0] - 0.1).abs() < 1e-12, "{t:?}");
        assert!(t[0] >= -0.13 && *t.last().expect("ticks") <= 0.41);
    }

    #[test]
    fn escapes_markup_in_labels() {
        let svg = line_chart("a<b & \"c\"", "x", "y", &[]);
        assert!(svg.contains("a&lt;b &amp; &quot;c&quot;"));
        assert!(!svg.contains("a<b"));
    }

    #[test]
    fn breaks_lines_at_missing_values() {
        let s = Series::line(
            "s",
            vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 2.0)],
        );
        let svg = line_chart("t", "x", "y", &[s]);
        let d = svg
            .split("<path d=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .expect("path");
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert_eq!(d.matches('L').count(), 1, "{d}");
    }
}
