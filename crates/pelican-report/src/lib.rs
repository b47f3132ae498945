//! pelican's reports (report Sec. 4.6 and 4.7): what a person reads after an evaluation run or a
//! demo, and what a CI job archives.
//!
//! A [`Report`] is a generic document: a title, [`Section`]s of [`Block`]s (paragraphs,
//! [`Table`]s, [`Figure`]s, images) and a machine-readable `data` value. Producers (the
//! evaluation-run engine, `pelican demo`) build one and [`write_report`] renders it to
//! `report.json`, `report.md` and a self-contained `report.html` (inline CSS, inline SVG plots,
//! images embedded as data URIs) plus a [`Manifest`] (`manifest.json`: pelican version, suite
//! and model hashes, seeds, settings, and the SHA-256 of every file written). Nothing here knows
//! about runs or models, so any producer can add its own tables.
//!
//! Module map:
//! - [`document`]: the report model ([`Report`], [`Section`], [`Block`], [`Table`], [`Figure`]).
//! - [`format`]: number formatting shared by producers (rates, p-values, intervals).
//! - [`markdown`]: [`Report`] -> GitHub-flavoured Markdown.
//! - [`html`]: [`Report`] -> one self-contained HTML page.
//! - [`svg`]: [`Figure`] -> inline SVG (scatter with interval bars and the y = x line; grouped
//!   bars with interval whiskers), written by hand so the output is small and deterministic.
//! - [`manifest`]: [`Manifest`], what produced a report.
//! - [`gif_strip`]: animated GIFs of predicted frames beside ground truth.
//! - [`write`]: [`write_report`], all files into one folder, each written atomically.
//! - [`error`]: [`ReportError`], what can go wrong.

pub mod document;
pub mod error;
pub mod format;
pub mod gif_strip;
pub mod html;
pub mod manifest;
pub mod markdown;
pub mod svg;
pub mod write;

pub use document::{
    Align, Bar, BarChart, BarGroup, Block, Figure, ImageBlock, Interval, Report, ScatterPlot,
    ScatterPoint, Section, Table,
};
pub use error::ReportError;
pub use gif_strip::{write_gif_strip, write_gif_strip_at};
pub use manifest::{FileEntry, Manifest, ModelEntry, SuiteEntry};
pub use write::{WrittenReport, write_report};
