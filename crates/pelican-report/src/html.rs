//! [`Report`] -> one self-contained HTML page: inline CSS, figures as inline SVG, images as
//! base64 data URIs. It opens from an archived CI artifact or an e-mail attachment with no
//! other file beside it.

use std::fmt::Write as _;

use crate::document::{Align, Block, Report, Table};
use crate::svg::{self, escape};

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;\
padding:0 1em;color:#222}h1{margin-bottom:.2em}.subtitle{color:#666;margin-top:0}\
table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:.3em .6em}\
th{background:#f3f3f3}td.r,th.r{text-align:right;font-variant-numeric:tabular-nums}\
caption{font-weight:bold;text-align:left;padding-bottom:.3em}figure{margin:1em 0}\
figcaption{color:#555;font-size:.9em}img{image-rendering:pixelated;max-width:100%}";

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
                    let _ = writeln!(out, "<p>{}</p>", escape(text));
                }
                Block::Table(table) => render_table(&mut out, table),
                Block::Figure(figure) => {
                    let _ = writeln!(out, "<figure>{}</figure>", svg::render(figure));
                }
                Block::Image(image) => match image_bytes(&image.file) {
                    Some(bytes) => {
                        let _ = writeln!(
                            out,
                            "<figure><img alt=\"{}\" src=\"data:{};base64,{}\">\
                             <figcaption>{}</figcaption></figure>",
                            escape(&image.caption),
                            mime_type(&image.file),
                            base64(&bytes),
                            escape(&image.caption)
                        );
                    }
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

fn render_table(out: &mut String, table: &Table) {
    out.push_str("<table>");
    if let Some(caption) = &table.caption {
        let _ = write!(out, "<caption>{}</caption>", escape(caption));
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
            let _ = write!(out, "<td{}>{}</td>", class(i), escape(c));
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
        assert!(html.contains("missing image gone.gif"));
        assert!(!html.contains("<script"));
    }
}
