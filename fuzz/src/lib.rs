//! Shared by the fuzz targets: the robot registry, loaded once per process, which the
//! embodiment-dependent validations check names, cameras and trajectories against.

use std::sync::LazyLock;

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;

/// The repository's robot registry (`robots/`).
pub static EMBODIMENTS: LazyLock<Embodiments> = LazyLock::new(|| {
    Embodiments::load(&bundled_robots_dir()).expect("the bundled robot registry loads")
});
