//! Trainer of the pixel-space world model (filled in next).
