//! Training of pelican's models in candle. `pelican-models` holds inference only; everything
//! that changes weights lives here (docs/ARCHITECTURE.md, "Crates").
//!
//! Module map:
//! - `pixel`: the pixel-space convolutional world model's trainer (one-step regression on
//!   simulator transitions, weighted on what moves, noise on the conditioning frame).

pub mod pixel;
pub mod seeded_init;
