//! [`Report`] -> GitHub-flavoured Markdown. Figures cannot be inlined in Markdown portably, so
//! each one links the SVG file [`crate::write_report`] writes beside `report.md`.

use std::fmt::Write as _;

use crate::document::{Align, Block, Report, Table};

/// Renders `report`; the i-th figure in document order links `figure_files[i]` (a path
/// relative to the Markdown file), or is named only when no file is given.
pub fn render(report: &Report, figure_files: &[String]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# {}\n", one_line(&report.title));
    if let Some(subtitle) = &report.subtitle {
        let _ = writeln!(out, "{}\n", one_line(subtitle));
    }
    let mut figure = 0;
    for section in &report.sections {
        let _ = writeln!(out, "## {}\n", one_line(&section.title));
        for block in &section.blocks {
            match block {
                Block::Text(text) => {
                    let _ = writeln!(out, "{}\n", text.trim_end());
                }
                Block::Table(table) => render_table(&mut out, table),
                Block::Figure(f) => {
                    let title = match f {
                        crate::document::Figure::Scatter(s) => &s.title,
                        crate::document::Figure::Bars(b) => &b.title,
                    };
                    match figure_files.get(figure) {
                        Some(file) => {
                            let _ = writeln!(out, "![{}]({file})\n", one_line(title));
                        }
                        None => {
                            let _ = writeln!(out, "*Figure: {}*\n", one_line(title));
                        }
                    }
                    figure += 1;
                }
                Block::Image(image) => {
                    let _ = writeln!(
                        out,
                        "![{}]({})\n\n*{}*\n",
                        one_line(&image.caption),
                        image.file,
                        one_line(&image.caption)
                    );
                }
            }
        }
    }
    out
}

fn render_table(out: &mut String, table: &Table) {
    if let Some(caption) = &table.caption {
        let _ = writeln!(out, "**{}**\n", one_line(caption));
    }
    let columns = table
        .rows
        .iter()
        .map(Vec::len)
        .chain([table.header.len()])
        .max()
        .unwrap_or(0);
    if columns == 0 {
        return;
    }
    let cell = |row: &[String], i: usize| row.get(i).map(|c| escape_cell(c)).unwrap_or_default();
    let header: Vec<String> = (0..columns).map(|i| cell(&table.header, i)).collect();
    let _ = writeln!(out, "| {} |", header.join(" | "));
    let rule: Vec<&str> = (0..columns)
        .map(|i| match table.alignment(i) {
            Align::Left => ":---",
            Align::Right => "---:",
        })
        .collect();
    let _ = writeln!(out, "| {} |", rule.join(" | "));
    for row in &table.rows {
        let cells: Vec<String> = (0..columns).map(|i| cell(row, i)).collect();
        let _ = writeln!(out, "| {} |", cells.join(" | "));
    }
    out.push('\n');
}

/// A table cell: pipes escaped, line breaks as spaces (a cell is one line in GFM).
fn escape_cell(text: &str) -> String {
    one_line(text).replace('|', "\\|")
}

fn one_line(text: &str) -> String {
    text.replace(['\r', '\n'], " ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::document::{Figure, ScatterPlot, Section};

    #[test]
    fn renders_sections_tables_and_figure_links() {
        let report = Report::new("Run r1").with_section(
            Section::new("Policies")
                .text("Two policies.")
                .table(
                    Table::new(["policy", "rate"])
                        .with_caption("Estimates")
                        .row(["a|b", "0.500"]),
                )
                .figure(Figure::Scatter(ScatterPlot {
                    title: "Estimated vs reference".into(),
                    x_label: "reference".into(),
                    y_label: "estimated".into(),
                    x_range: (0.0, 1.0),
                    y_range: (0.0, 1.0),
                    diagonal: true,
                    points: vec![],
                })),
        );
        let md = render(&report, &["figures/figure_01.svg".into()]);
        assert!(md.starts_with("# Run r1\n"));
        assert!(md.contains("## Policies"));
        assert!(md.contains("| policy | rate |\n| :--- | ---: |\n| a\\|b | 0.500 |"));
        assert!(md.contains("![Estimated vs reference](figures/figure_01.svg)"));
        assert!(render(&report, &[]).contains("*Figure: Estimated vs reference*"));
    }
}
