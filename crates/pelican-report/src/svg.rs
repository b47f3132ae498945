//! [`Figure`] -> SVG, written by hand: a few dozen elements per plot, deterministic output
//! (fixed number formatting), no font files and no plotting dependency.
//!
//! Layout: a 480 x 360 canvas with margins for tick labels (a bar chart grows downwards by one
//! line per extra line of its wrapped group labels); data coordinates map linearly into the
//! plot area; values outside the axis range are clamped to its edge so a point never escapes
//! the frame. No text leaves the canvas: widths are estimated from a conservative average
//! glyph width ([`CHAR_WIDTH`] of the font size), group labels wrap at word boundaries to their
//! group's width, and a point label that would pass the right edge sits left of its point
//! (checked by laying the page out in a browser, `tests/browser.rs`).

use std::fmt::Write as _;

use crate::document::{BarChart, Figure, Interval, ScatterPlot};

const WIDTH: f64 = 480.0;
const HEIGHT: f64 = 360.0;
const LEFT: f64 = 56.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 32.0;
const BOTTOM: f64 = 52.0;
/// Estimated advance of one character as a fraction of the font size (sans-serif averages
/// about 0.5; 0.62 leaves room for wide glyphs).
const CHAR_WIDTH: f64 = 0.62;
/// Line height of 11 px text.
const LINE: f64 = 12.0;
/// Smallest distance of any text from the canvas edge.
const EDGE: f64 = 3.0;

/// Estimated width in px of `text` at `font_size`.
fn text_width(text: &str, font_size: f64) -> f64 {
    text.chars().count() as f64 * CHAR_WIDTH * font_size
}

/// Splits `text` into lines of at most `width` px at 11 px (at word boundaries; a single word
/// wider than that is cut into pieces).
fn wrap(text: &str, width: f64) -> Vec<String> {
    let max_chars = ((width / (CHAR_WIDTH * 11.0)).floor() as usize).max(1);
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let mut word: Vec<char> = word.chars().collect();
        while word.len() > max_chars {
            if !line.is_empty() {
                lines.push(std::mem::take(&mut line));
            }
            lines.push(word.drain(..max_chars).collect());
        }
        let word: String = word.into_iter().collect();
        if word.is_empty() {
            continue;
        }
        if line.is_empty() {
            line = word;
        } else if line.chars().count() + 1 + word.chars().count() <= max_chars {
            line.push(' ');
            line.push_str(&word);
        } else {
            lines.push(std::mem::replace(&mut line, word));
        }
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    lines
}

/// Colours of bar series and point labels, cycled (colour-blind-safe Okabe-Ito palette).
const PALETTE: [&str; 8] = [
    "#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000",
];

/// Renders `figure` as a standalone `<svg>` element.
pub fn render(figure: &Figure) -> String {
    match figure {
        Figure::Scatter(plot) => scatter(plot),
        Figure::Bars(chart) => bars(chart),
    }
}

/// Escapes text for XML content and attributes.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// Linear map of one axis from data to pixels.
#[derive(Clone, Copy)]
struct Axis {
    lo: f64,
    hi: f64,
    from: f64,
    to: f64,
}

impl Axis {
    fn new(range: (f64, f64), from: f64, to: f64) -> Self {
        let (lo, hi) = if range.0.is_finite() && range.1.is_finite() && range.1 > range.0 {
            range
        } else {
            (0.0, 1.0)
        };
        Self { lo, hi, from, to }
    }

    fn map(&self, value: f64) -> f64 {
        let v = if value.is_finite() { value } else { self.lo };
        let t = ((v - self.lo) / (self.hi - self.lo)).clamp(0.0, 1.0);
        self.from + t * (self.to - self.from)
    }

    /// Five evenly spaced ticks including both ends.
    fn ticks(&self) -> impl Iterator<Item = f64> + '_ {
        (0..=4).map(move |i| self.lo + (self.hi - self.lo) * f64::from(i) / 4.0)
    }
}

fn header(out: &mut String, title: &str, height: f64) {
    let _ = write!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {WIDTH} {height}\" \
         width=\"{WIDTH}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"11\" \
         role=\"img\" aria-label=\"{}\">",
        escape(title)
    );
    // A title too wide for the canvas at 13 px is set smaller (never below 9 px).
    let size = (13.0_f64)
        .min((WIDTH - 2.0 * EDGE) / (text_width(title, 1.0) * 1.1).max(1e-9))
        .max(9.0);
    let _ = write!(
        out,
        "<rect width=\"{WIDTH}\" height=\"{height}\" fill=\"white\"/>\
         <text x=\"{:.1}\" y=\"18\" text-anchor=\"middle\" font-size=\"{size:.1}\" \
         font-weight=\"bold\">{}</text>",
        WIDTH / 2.0,
        escape(title)
    );
}

fn y_axis(out: &mut String, y: &Axis, label: &str) {
    for tick in y.ticks() {
        let py = y.map(tick);
        let _ = write!(
            out,
            "<line x1=\"{LEFT}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            WIDTH - RIGHT,
            LEFT - 6.0,
            py + 4.0,
            tick_label(tick)
        );
    }
    let mid = (TOP + HEIGHT - BOTTOM) / 2.0;
    let _ = write!(
        out,
        "<text x=\"14\" y=\"{mid:.1}\" text-anchor=\"middle\" \
         transform=\"rotate(-90 14 {mid:.1})\">{}</text>",
        escape(label)
    );
}

fn frame(out: &mut String) {
    let _ = write!(
        out,
        "<rect x=\"{LEFT}\" y=\"{TOP}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" \
         stroke=\"#333\"/>",
        WIDTH - LEFT - RIGHT,
        HEIGHT - TOP - BOTTOM
    );
}

fn tick_label(value: f64) -> String {
    let text = format!("{value:.2}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text.is_empty() || text == "-" {
        "0".to_string()
    } else {
        text.to_string()
    }
}

fn scatter(plot: &ScatterPlot) -> String {
    let x = Axis::new(plot.x_range, LEFT, WIDTH - RIGHT);
    let y = Axis::new(plot.y_range, HEIGHT - BOTTOM, TOP);
    let mut out = String::new();
    header(&mut out, &plot.title, HEIGHT);
    y_axis(&mut out, &y, &plot.y_label);
    for tick in x.ticks() {
        let px = x.map(tick);
        let _ = write!(
            out,
            "<line x1=\"{px:.1}\" y1=\"{TOP}\" x2=\"{px:.1}\" y2=\"{:.1}\" stroke=\"#e5e5e5\"/>\
             <text x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            HEIGHT - BOTTOM,
            HEIGHT - BOTTOM + 16.0,
            tick_label(tick)
        );
    }
    let _ = write!(
        out,
        "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
        (LEFT + WIDTH - RIGHT) / 2.0,
        HEIGHT - 12.0,
        escape(&plot.x_label)
    );
    frame(&mut out);
    if plot.diagonal {
        // y = x over the part of the plot where both axes overlap.
        let lo = x.lo.max(y.lo);
        let hi = x.hi.min(y.hi);
        if hi > lo {
            let _ = write!(
                out,
                "<line class=\"diagonal\" x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" \
                 stroke=\"#888\" stroke-dasharray=\"5 4\"/>",
                x.map(lo),
                y.map(lo),
                x.map(hi),
                y.map(hi)
            );
        }
    }
    let mut labelled: Vec<(f64, f64)> = Vec::new();
    for (i, point) in plot.points.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let (px, py) = (x.map(point.x), y.map(point.y));
        // Labels sit above the point, below it near the top edge, and stack when points
        // coincide (equal rates are common with few conditions).
        let stacked = labelled
            .iter()
            .filter(|&&(lx, ly)| (lx - px).abs() < 1.0 && (ly - py).abs() < 1.0)
            .count() as f64;
        labelled.push((px, py));
        let label_y = if py - 6.0 - 12.0 * stacked < TOP + 10.0 {
            py + 16.0 + 12.0 * stacked
        } else {
            py - 6.0 - 12.0 * stacked
        };
        if let Some(Interval { lower, upper }) = point.y_interval {
            let _ = write!(
                out,
                "<line class=\"interval\" x1=\"{px:.1}\" y1=\"{:.1}\" x2=\"{px:.1}\" \
                 y2=\"{:.1}\" stroke=\"{colour}\" stroke-width=\"1.5\"/>",
                y.map(lower),
                y.map(upper)
            );
            for end in [lower, upper] {
                let _ = write!(
                    out,
                    "<line x1=\"{:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" \
                     stroke=\"{colour}\" stroke-width=\"1.5\"/>",
                    px - 4.0,
                    y.map(end),
                    px + 4.0,
                    y.map(end)
                );
            }
        }
        if let Some(Interval { lower, upper }) = point.x_interval {
            let _ = write!(
                out,
                "<line class=\"interval\" x1=\"{:.1}\" y1=\"{py:.1}\" x2=\"{:.1}\" \
                 y2=\"{py:.1}\" stroke=\"{colour}\" stroke-width=\"1.5\"/>",
                x.map(lower),
                x.map(upper)
            );
        }
        // Right of the point, or left of it where the label would pass the right edge.
        let (label_x, anchor) = if px + 6.0 + text_width(&point.label, 11.0) > WIDTH - EDGE {
            (px - 6.0, "end")
        } else {
            (px + 6.0, "start")
        };
        let _ = write!(
            out,
            "<circle class=\"point\" cx=\"{px:.1}\" cy=\"{py:.1}\" r=\"4\" fill=\"{colour}\">\
             <title>{}: ({:.3}, {:.3})</title></circle>\
             <text x=\"{label_x:.1}\" y=\"{label_y:.1}\" text-anchor=\"{anchor}\" \
             fill=\"{colour}\">{}</text>",
            escape(&point.label),
            point.x,
            point.y,
            escape(&point.label)
        );
    }
    out.push_str("</svg>");
    out
}

fn bars(chart: &BarChart) -> String {
    let y = Axis::new(chart.y_range, HEIGHT - BOTTOM, TOP);
    let groups = chart.groups.len().max(1) as f64;
    let series = chart.series.len().max(1) as f64;
    let group_width = (WIDTH - LEFT - RIGHT) / groups;
    // Group labels wrap to their group's width (less a small gap); the canvas grows by the
    // extra lines, so the legend stays below them.
    let labels: Vec<Vec<String>> = chart
        .groups
        .iter()
        .map(|g| wrap(&g.label, group_width - 4.0))
        .collect();
    let extra_lines = labels.iter().map(Vec::len).max().unwrap_or(1).max(1) - 1;
    let height = HEIGHT + LINE * extra_lines as f64;
    let mut out = String::new();
    header(&mut out, &chart.title, height);
    y_axis(&mut out, &y, &chart.y_label);
    frame(&mut out);
    let bar_width = group_width * 0.8 / series;
    let base = y.map(y.lo.max(0.0).min(y.hi));
    for (g, group) in chart.groups.iter().enumerate() {
        let left = LEFT + g as f64 * group_width + group_width * 0.1;
        for (s, bar) in group.bars.iter().enumerate() {
            let Some(bar) = bar else { continue };
            let colour = PALETTE[s % PALETTE.len()];
            let bx = left + s as f64 * bar_width;
            let top = y.map(bar.value);
            let (y0, h) = if top < base {
                (top, base - top)
            } else {
                (base, top - base)
            };
            let _ = write!(
                out,
                "<rect class=\"bar\" x=\"{bx:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" \
                 height=\"{h:.1}\" fill=\"{colour}\"><title>{} / {}: {:.3}</title></rect>",
                (bar_width - 1.0).max(1.0),
                escape(&group.label),
                escape(chart.series.get(s).map_or("", String::as_str)),
                bar.value
            );
            if let Some(Interval { lower, upper }) = bar.interval {
                let cx = bx + bar_width / 2.0;
                let _ = write!(
                    out,
                    "<line class=\"interval\" x1=\"{cx:.1}\" y1=\"{:.1}\" x2=\"{cx:.1}\" \
                     y2=\"{:.1}\" stroke=\"#222\"/>",
                    y.map(lower),
                    y.map(upper)
                );
            }
        }
        let centre = LEFT + (g as f64 + 0.5) * group_width;
        let _ = write!(out, "<text class=\"group\" text-anchor=\"middle\">");
        for (i, line) in labels[g].iter().enumerate() {
            let _ = write!(
                out,
                "<tspan x=\"{centre:.1}\" y=\"{:.1}\">{}</tspan>",
                HEIGHT - BOTTOM + 16.0 + LINE * i as f64,
                escape(line)
            );
        }
        out.push_str("</text>");
    }
    // Legend along the bottom edge.
    let mut lx = LEFT;
    for (s, name) in chart.series.iter().enumerate() {
        let colour = PALETTE[s % PALETTE.len()];
        let _ = write!(
            out,
            "<rect x=\"{lx:.1}\" y=\"{:.1}\" width=\"10\" height=\"10\" fill=\"{colour}\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
            height - 20.0,
            lx + 14.0,
            height - 11.0,
            escape(name)
        );
        lx += 24.0 + text_width(name, 11.0);
    }
    out.push_str("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::{Bar, BarGroup, ScatterPoint};

    fn plot() -> ScatterPlot {
        ScatterPlot {
            title: "Estimated <vs> reference".into(),
            x_label: "reference".into(),
            y_label: "estimated".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
            diagonal: true,
            points: vec![
                ScatterPoint {
                    label: "ckpt_1".into(),
                    x: 0.25,
                    y: 0.5,
                    x_interval: None,
                    y_interval: Some(Interval::new(0.3, 0.7)),
                },
                ScatterPoint {
                    label: "ckpt_2".into(),
                    x: 2.0,
                    y: f64::NAN,
                    x_interval: None,
                    y_interval: None,
                },
            ],
        }
    }

    #[test]
    fn scatter_has_points_intervals_and_the_diagonal() {
        let svg = render(&Figure::Scatter(plot()));
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert!(svg.ends_with("</svg>"));
        assert_eq!(svg.matches("class=\"point\"").count(), 2);
        assert_eq!(svg.matches("class=\"interval\"").count(), 1);
        assert_eq!(svg.matches("class=\"diagonal\"").count(), 1);
        assert!(svg.contains("Estimated &lt;vs&gt; reference"));
        // The diagonal runs from (0,0) at the bottom-left to (1,1) at the top-right.
        assert!(svg.contains(&format!(
            "x1=\"{LEFT:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{TOP:.1}\"",
            HEIGHT - BOTTOM,
            WIDTH - RIGHT
        )));
        // (0.25, 0.5) maps into the plot area; out-of-range and NaN values are clamped.
        let x = LEFT + 0.25 * (WIDTH - LEFT - RIGHT);
        let y = (HEIGHT - BOTTOM) - 0.5 * (HEIGHT - BOTTOM - TOP);
        assert!(
            svg.contains(&format!("cx=\"{x:.1}\" cy=\"{y:.1}\"")),
            "{svg}"
        );
        assert!(svg.contains(&format!(
            "cx=\"{:.1}\" cy=\"{:.1}\"",
            WIDTH - RIGHT,
            HEIGHT - BOTTOM
        )));
        assert_eq!(svg, render(&Figure::Scatter(plot())), "deterministic");
    }

    #[test]
    fn bars_draw_one_rect_per_value_and_skip_gaps() {
        let chart = BarChart {
            title: "Per task".into(),
            y_label: "success".into(),
            y_range: (0.0, 1.0),
            series: vec!["estimated".into(), "reference".into()],
            groups: vec![
                BarGroup {
                    label: "pick".into(),
                    bars: vec![
                        Some(Bar {
                            value: 0.4,
                            interval: Some(Interval::new(0.2, 0.6)),
                        }),
                        Some(Bar {
                            value: 0.5,
                            interval: None,
                        }),
                    ],
                },
                BarGroup {
                    label: "stack".into(),
                    bars: vec![
                        Some(Bar {
                            value: 0.9,
                            interval: None,
                        }),
                        None,
                    ],
                },
            ],
        };
        let svg = render(&Figure::Bars(chart));
        assert_eq!(svg.matches("class=\"bar\"").count(), 3);
        assert_eq!(svg.matches("class=\"interval\"").count(), 1);
        assert!(svg.contains(">estimated</text>") && svg.contains(">stack</tspan>"));
    }

    #[test]
    fn long_group_labels_wrap_and_grow_the_canvas() {
        assert_eq!(wrap("a bb ccc", 1000.0), ["a bb ccc"]);
        assert_eq!(
            wrap("evaluator on simulator video", 70.0),
            ["evaluator", "on", "simulator", "video"]
        );
        assert_eq!(wrap("abcdefghijkl", 34.0), ["abcd", "efgh", "ijkl"]);
        assert_eq!(wrap("", 50.0), [""]);
        let chart = BarChart {
            title: "t".into(),
            y_label: "y".into(),
            y_range: (0.0, 1.0),
            series: vec!["s".into()],
            groups: (0..6)
                .map(|i| BarGroup {
                    label: format!("method number {i} with a long name"),
                    bars: vec![Some(Bar {
                        value: 0.5,
                        interval: None,
                    })],
                })
                .collect(),
        };
        let svg = render(&Figure::Bars(chart));
        assert!(svg.contains("<tspan"), "{svg}");
        assert!(
            !svg.contains(&format!("height=\"{HEIGHT}\"")),
            "the canvas grew: {svg}"
        );
    }

    #[test]
    fn a_point_label_at_the_right_edge_sits_left_of_the_point() {
        let mut p = plot();
        p.points[1].label = "a rather long checkpoint name".into();
        let svg = render(&Figure::Scatter(p));
        assert!(svg.contains("text-anchor=\"end\" fill="), "{svg}");
    }
}
