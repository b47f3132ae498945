//! [`Report`] -> one self-contained HTML page: inline CSS, figures as inline SVG, images as
//! base64 data URIs. It opens from an archived CI artifact or an e-mail attachment with no
//! other file beside it.

use std::fmt::Write as _;

use crate::document::{Align, Block, ImageBlock, Report, Table};
use crate::svg::{self, escape};

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;\
padding:0 1em;color:#222}h1{margin-bottom:.2em}.subtitle{color:#666;margin-top:0}\
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:.3em .6em}\
th{background:#f3f3f3}td.r,th.r{text-align:right;font-variant-numeric:tabular-nums}\
caption{font-weight:bold;text-align:left;padding-bottom:.3em}figure{margin:1em 0}\
figcaption{color:#555;font-size:.9em}img{image-rendering:pixelated;image-rendering:crisp-edges;\
image-rendering:pixelated}img.strip{max-width:none}.scroll{overflow-x:auto}\
.panels{display:flex;font-size:.9em;color:#333}.panels span{text-align:center}\
code{font-family:ui-monospace,monospace;font-size:.92em;background:#f3f3f3;padding:0 .2em;\
border-radius:3px}";

/// Smallest laid-out size in px of one panel of a rollout strip (and of any image): frames are
/// enlarged by a whole factor, nearest neighbour (`image-rendering: pixelated`), to reach it.
pub const MIN_PANEL_PX: u32 = 256;

/// Renders `report`. `image_bytes(file)` returns the bytes of an image block's file (relative to
/// the report folder), or `None` when it cannot be read (the page then names the missing file).
pub fn render(report: &Report, image_bytes: &dyn Fn(&str) -> Option<Vec<u8>>) -> String {
    let mut out = String::new();
    let _ = write!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        escape(&report.title),
        escape(&report.title)
    );
    if let Some(subtitle) = &report.subtitle {
        let _ = writeln!(out, "<p class=\"subtitle\">{}</p>", escape(subtitle));
    }
    for section in &report.sections {
        let _ = writeln!(out, "<section><h2>{}</h2>", escape(&section.title));
        for block in &section.blocks {
            match block {
                Block::Text(text) => {
                    let _ = writeln!(out, "<p>{}</p>", inline(text));
                }
                Block::Table(table) => render_table(&mut out, table),
                Block::Figure(figure) => {
                    let _ = writeln!(out, "<figure>{}</figure>", svg::render(figure));
                }
                Block::Image(image) => match image_bytes(&image.file) {
                    Some(bytes) => render_image(&mut out, image, &bytes),
                    None => {
                        let _ = writeln!(
                            out,
                            "<p><em>missing image {}: {}</em></p>",
                            escape(&image.file),
                            escape(&image.caption)
                        );
                    }
                },
            }
        }
        out.push_str("</section>\n");
    }
    out.push_str("</body></html>\n");
    out
}

/// An image enlarged by the smallest whole factor that makes each panel (a rollout strip holds
/// two panels, predicted | truth, [`crate::gif_strip`]) at least [`MIN_PANEL_PX`] on both
/// sides, with the panel names above it.
fn render_image(out: &mut String, image: &ImageBlock, bytes: &[u8]) {
    let src = format!("data:{};base64,{}", mime_type(&image.file), base64(bytes));
    let Some((w, h)) = image_size(bytes) else {
        let _ = writeln!(
            out,
            "<figure><img alt=\"{}\" src=\"{src}\"><figcaption>{}</figcaption></figure>",
            escape(&image.caption),
            inline(&image.caption)
        );
        return;
    };
    let panels = if image.panels.is_empty() {
        1
    } else {
        image.panels.len() as u32
    };
    let panel_w = (w.saturating_sub(crate::gif_strip::GAP * (panels - 1)) / panels).max(1);
    let scale = MIN_PANEL_PX.div_ceil(panel_w.min(h).max(1)).max(1);
    let (dw, dh) = (w * scale, h * scale);
    out.push_str("<figure><div class=\"scroll\">");
    if !image.panels.is_empty() {
        let _ = write!(out, "<div class=\"panels\" style=\"width:{dw}px\">");
        for (i, name) in image.panels.iter().enumerate() {
            let gap = if i + 1 < image.panels.len() {
                crate::gif_strip::GAP * scale
            } else {
                0
            };
            let _ = write!(
                out,
                "<span style=\"width:{}px;margin-right:{gap}px\">{}</span>",
                panel_w * scale,
                inline(name)
            );
        }
        out.push_str("</div>");
    }
    let _ = writeln!(
        out,
        "<img class=\"strip\" alt=\"{}\" width=\"{dw}\" height=\"{dh}\" \
         style=\"width:{dw}px;height:{dh}px\" src=\"{src}\"></div>\
         <figcaption>{}</figcaption></figure>",
        escape(&image.caption),
        inline(&image.caption)
    );
}

/// Width and height of a GIF (logical screen) or PNG (IHDR) from its header.
fn image_size(bytes: &[u8]) -> Option<(u32, u32)> {
    if bytes.len() >= 10 && (bytes.starts_with(b"GIF87a") || bytes.starts_with(b"GIF89a")) {
        let w = u16::from_le_bytes([bytes[6], bytes[7]]);
        let h = u16::from_le_bytes([bytes[8], bytes[9]]);
        return (w > 0 && h > 0).then_some((u32::from(w), u32::from(h)));
    }
    if bytes.len() >= 24 && bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        let w = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
        let h = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
        return (w > 0 && h > 0).then_some((w, h));
    }
    None
}

/// Escaped text with Markdown inline code (`` `code` ``) as `<code>`; an unpaired backtick
/// stays literal.
pub fn inline(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(start) = rest.find('`') {
        let Some(len) = rest[start + 1..].find('`') else {
            break;
        };
        out.push_str(&escape(&rest[..start]));
        let _ = write!(
            out,
            "<code>{}</code>",
            escape(&rest[start + 1..start + 1 + len])
        );
        rest = &rest[start + 1 + len + 1..];
    }
    out.push_str(&escape(rest));
    out
}

fn render_table(out: &mut String, table: &Table) {
    out.push_str("<table>");
    if let Some(caption) = &table.caption {
        let _ = write!(out, "<caption>{}</caption>", inline(caption));
    }
    let class = |i: usize| match table.alignment(i) {
        Align::Left => "",
        Align::Right => " class=\"r\"",
    };
    out.push_str("<thead><tr>");
    for (i, h) in table.header.iter().enumerate() {
        let _ = write!(out, "<th{}>{}</th>", class(i), escape(h));
    }
    out.push_str("</tr></thead><tbody>");
    for row in &table.rows {
        out.push_str("<tr>");
        for (i, c) in row.iter().enumerate() {
            let _ = write!(out, "<td{}>{}</td>", class(i), inline(c));
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table>\n");
}

fn mime_type(file: &str) -> &'static str {
    let lower = file.to_ascii_lowercase();
    if lower.ends_with(".gif") {
        "image/gif"
    } else if lower.ends_with(".png") {
        "image/png"
    } else if lower.ends_with(".jpg") || lower.ends_with(".jpeg") {
        "image/jpeg"
    } else if lower.ends_with(".svg") {
        "image/svg+xml"
    } else {
        "application/octet-stream"
    }
}

/// Standard base64 with padding (RFC 4648 section 4).
pub fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= chunk.len() {
                out.push(char::from(ALPHABET[((n >> shift) & 63) as usize]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::Section;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (input, expected) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(input.as_bytes()), expected, "{input}");
        }
    }

    #[test]
    fn page_escapes_text_and_embeds_images() {
        let report = Report::new("R <1>").with_section(
            Section::new("S")
                .text("a & b")
                .table(Table::new(["x", "y"]).row(["<b>", "1"]))
                .image("strip.gif", "predicted | truth")
                .image("gone.gif", "missing"),
        );
        let html = render(&report, &|file| {
            (file == "strip.gif").then(|| b"GIF89a".to_vec())
        });
        assert!(html.contains("<title>R &lt;1&gt;</title>"));
        assert!(html.contains("<p>a &amp; b</p>"));
        assert!(html.contains("<td>&lt;b&gt;</td><td class=\"r\">1</td>"));
        assert!(html.contains("src=\"data:image/gif;base64,R0lGODlh\""));
        assert!(html.contains("<figcaption>predicted | truth</figcaption>"));
        assert!(html.contains("missing image gone.gif"));
        assert!(!html.contains("<script"));
    }

    #[test]
    fn inline_code_becomes_code_elements() {
        assert_eq!(
            inline("run `pelican demo` on <x> & `a<b>`"),
            "run <code>pelican demo</code> on &lt;x&gt; &amp; <code>a&lt;b&gt;</code>"
        );
        assert_eq!(inline("a ` alone"), "a ` alone");
        assert_eq!(inline("``"), "<code></code>");
        let report = Report::new("R").with_section(
            Section::new("S")
                .text("task `pick_place`")
                .table(Table::new(["x"]).row(["`code`"])),
        );
        let html = render(&report, &|_| None);
        assert!(
            html.contains("<p>task <code>pick_place</code></p>"),
            "{html}"
        );
        assert!(html.contains("<td><code>code</code></td>"), "{html}");
        assert!(!html.contains('`'), "{html}");
    }

    #[test]
    fn small_strips_are_enlarged_by_a_whole_factor_to_256_px_panels() {
        // A 2 x 64 x 48 strip with a 2-px gap: 130 x 48 -> factor ceil(256 / 48) = 6.
        let mut gif = b"GIF89a".to_vec();
        gif.extend(130_u16.to_le_bytes());
        gif.extend(48_u16.to_le_bytes());
        assert_eq!(image_size(&gif), Some((130, 48)));
        let report = Report::new("R").with_section(Section::new("S").strip(
            "s.gif",
            "c",
            ["world model", "simulator"],
        ));
        let html = render(&report, &|_| Some(gif.clone()));
        assert!(html.contains("width=\"780\" height=\"288\""), "{html}");
        assert!(
            html.contains("<span style=\"width:384px;margin-right:12px\">world model</span>"),
            "{html}"
        );
        assert!(html.contains("image-rendering:pixelated"));
    }
}
