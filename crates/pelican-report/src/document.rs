//! The report model. Producers fill it; [`crate::markdown`], [`crate::html`] and
//! `report.json` render it. Every type is plain data with serde support, so `report.json` holds
//! the same tables a person reads.

use serde::{Deserialize, Serialize};

/// A closed interval `[lower, upper]` (the one type the statistics produce).
pub use pelican_data::Interval;

/// A whole report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub title: String,
    /// One line under the title (run id, suite, date).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub subtitle: Option<String>,
    pub sections: Vec<Section>,
    /// Machine-readable content for `report.json` (e.g. the run summary), `null` when the
    /// tables say everything.
    #[serde(default)]
    pub data: serde_json::Value,
}

impl Report {
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            ..Self::default()
        }
    }

    /// Appends `section` and returns the report, for builder-style construction.
    pub fn with_section(mut self, section: Section) -> Self {
        self.sections.push(section);
        self
    }
}

/// A titled part of a report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Section {
    pub title: String,
    pub blocks: Vec<Block>,
}

impl Section {
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            blocks: Vec::new(),
        }
    }

    pub fn text(mut self, text: impl Into<String>) -> Self {
        self.blocks.push(Block::Text(text.into()));
        self
    }

    pub fn table(mut self, table: Table) -> Self {
        self.blocks.push(Block::Table(table));
        self
    }

    pub fn figure(mut self, figure: Figure) -> Self {
        self.blocks.push(Block::Figure(figure));
        self
    }

    pub fn image(mut self, file: impl Into<String>, caption: impl Into<String>) -> Self {
        self.blocks.push(Block::Image(ImageBlock {
            file: file.into(),
            caption: caption.into(),
            panels: Vec::new(),
        }));
        self
    }

    /// A strip of panels side by side (e.g. [`crate::write_gif_strip`]'s predicted | truth),
    /// named left to right; HTML draws each panel at 256 px or more with its name above it.
    pub fn strip<S: Into<String>>(
        mut self,
        file: impl Into<String>,
        caption: impl Into<String>,
        panels: impl IntoIterator<Item = S>,
    ) -> Self {
        self.blocks.push(Block::Image(ImageBlock {
            file: file.into(),
            caption: caption.into(),
            panels: panels.into_iter().map(Into::into).collect(),
        }));
        self
    }
}

/// One element of a section; in JSON `{"kind": "table", "content": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", content = "content", rename_all = "snake_case")]
pub enum Block {
    /// A paragraph of plain text (no markup; HTML-escaped when rendered).
    Text(String),
    Table(Table),
    Figure(Figure),
    /// An image file in the report folder (e.g. a GIF strip); Markdown links it, HTML embeds it.
    Image(ImageBlock),
}

/// An image file next to the report files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageBlock {
    /// Path relative to the report folder, `/`-separated.
    pub file: String,
    pub caption: String,
    /// Names of the panels laid side by side in the image, left to right (a rollout strip:
    /// prediction, ground truth); empty for a plain image.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub panels: Vec<String>,
}

/// Column alignment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Align {
    #[default]
    Left,
    Right,
}

/// A table of preformatted cells.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Table {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub caption: Option<String>,
    pub header: Vec<String>,
    /// One alignment per column; missing entries are left-aligned.
    #[serde(default)]
    pub align: Vec<Align>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    /// A table with `header`; the first column left-aligned, the others right-aligned (names
    /// then numbers, the common case).
    pub fn new<S: Into<String>>(header: impl IntoIterator<Item = S>) -> Self {
        let header: Vec<String> = header.into_iter().map(Into::into).collect();
        let align = (0..header.len())
            .map(|i| if i == 0 { Align::Left } else { Align::Right })
            .collect();
        Self {
            caption: None,
            header,
            align,
            rows: Vec::new(),
        }
    }

    /// Left-aligns the given columns (text rather than numbers).
    pub fn left(mut self, columns: &[usize]) -> Self {
        for &c in columns {
            if let Some(a) = self.align.get_mut(c) {
                *a = Align::Left;
            }
        }
        self
    }

    pub fn with_caption(mut self, caption: impl Into<String>) -> Self {
        self.caption = Some(caption.into());
        self
    }

    pub fn row<S: Into<String>>(mut self, cells: impl IntoIterator<Item = S>) -> Self {
        self.push_row(cells);
        self
    }

    pub fn push_row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        self.rows.push(cells.into_iter().map(Into::into).collect());
    }

    pub(crate) fn alignment(&self, column: usize) -> Align {
        self.align.get(column).copied().unwrap_or_default()
    }
}

/// A plot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Figure {
    Scatter(ScatterPlot),
    Bars(BarChart),
}

/// Points with optional interval bars, e.g. estimated vs reference success per policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScatterPlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Axis ranges `(min, max)`; both axes share [0, 1] for success rates.
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    /// Draw the y = x line (perfect agreement).
    pub diagonal: bool,
    pub points: Vec<ScatterPoint>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScatterPoint {
    pub label: String,
    pub x: f64,
    pub y: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub x_interval: Option<Interval>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub y_interval: Option<Interval>,
}

/// Grouped bars: one group per label, one bar per series inside each group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub y_range: (f64, f64),
    /// Series names, in bar order within a group (the legend).
    pub series: Vec<String>,
    pub groups: Vec<BarGroup>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BarGroup {
    pub label: String,
    /// One entry per series; `None` leaves a gap (no value for that series).
    pub bars: Vec<Option<Bar>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bar {
    pub value: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interval: Option<Interval>,
}
