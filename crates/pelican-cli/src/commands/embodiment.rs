//! `pelican fk`, `pelican project` and `pelican render`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pelican_embodiment::layout::unified_rows;
use pelican_embodiment::{
    ActionRows, Camera, CameraSpec, Clamp, Registry, UNIFIED_DIM, fk_report_from_urdf,
    render_to_dir,
};

use crate::cli::{FkArgs, OutputFormat, ProjectArgs, RenderArgs};
use crate::error::CliError;

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, expected: &str) -> Result<T, CliError> {
    let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| CliError::Input {
        path: path.to_path_buf(),
        reason: format!("expected {expected}: {e}"),
    })
}

fn embodiment(e: pelican_embodiment::EmbodimentError) -> CliError {
    CliError::Model(e.to_string())
}

fn clamp(flag: bool) -> Clamp {
    if flag { Clamp::Clamp } else { Clamp::Reject }
}

/// The registry folder: the flag, else `./robots`, else this source tree's.
pub fn robots_dir(flag: Option<&Path>) -> PathBuf {
    match flag {
        Some(dir) => dir.to_path_buf(),
        None if Path::new("robots").is_dir() => PathBuf::from("robots"),
        None => pelican_embodiment::registry::bundled_robots_dir(),
    }
}

pub fn fk(args: FkArgs) -> Result<(), CliError> {
    let joints: BTreeMap<String, f64> =
        read_json(&args.joints, "a JSON object of joint name -> value")?;
    let report = fk_report_from_urdf(&args.urdf, &joints, clamp(args.clamp)).map_err(embodiment)?;
    match args.format {
        OutputFormat::Json => println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(|e| CliError::Model(e.to_string()))?
        ),
        OutputFormat::Table => {
            for (link, pose) in &report.links {
                let p = pose.position;
                println!("{link:<32} [{:>9.5}, {:>9.5}, {:>9.5}]", p[0], p[1], p[2]);
            }
        }
    }
    Ok(())
}

pub fn project(args: ProjectArgs) -> Result<(), CliError> {
    let spec: CameraSpec = read_json(&args.camera, "a camera object")?;
    let camera = Camera::new(spec).map_err(|e| CliError::Input {
        path: args.camera.clone(),
        reason: e.to_string(),
    })?;
    let points: Vec<[f64; 3]> = read_json(&args.points, "a JSON list of [x, y, z]")?;
    let pixels = camera.project(&points);
    match args.format {
        OutputFormat::Json => println!("{}", serde_json::json!({ "pixels": pixels })),
        OutputFormat::Table => {
            for (point, pixel) in points.iter().zip(&pixels) {
                match pixel {
                    Some([u, v]) => println!("{point:?} -> [{u:.4}, {v:.4}]"),
                    None => println!("{point:?} -> behind the camera"),
                }
            }
        }
    }
    Ok(())
}

pub fn render(args: RenderArgs) -> Result<(), CliError> {
    let registry = Registry::load(&robots_dir(args.robots.as_deref())).map_err(embodiment)?;
    let robot = registry.get(&args.robot).map_err(embodiment)?;
    let camera_path = Path::new(&args.camera);
    let camera = if camera_path.is_file() {
        let spec: CameraSpec = read_json(camera_path, "a camera object")?;
        Camera::new(spec).map_err(|e| CliError::Input {
            path: camera_path.to_path_buf(),
            reason: e.to_string(),
        })?
    } else {
        robot.camera(&args.camera).map_err(embodiment)?.clone()
    };
    let rows: Vec<Vec<f64>> = read_json(&args.actions, "a JSON list of rows of numbers")?;
    let native_width = robot.model().actuated_joints().count();
    let unified;
    let actions = match rows.first().map(Vec::len) {
        Some(UNIFIED_DIM) if native_width != UNIFIED_DIM => {
            unified = unified_rows(&rows).map_err(embodiment)?;
            ActionRows::Unified(&unified)
        }
        _ => ActionRows::Native(&rows),
    };
    let output = render_to_dir(
        robot,
        &camera,
        actions,
        clamp(args.clamp),
        &args.out,
        args.fps,
    )
    .map_err(embodiment)?;
    println!(
        "{}",
        serde_json::json!({
            "out": args.out.display().to_string(),
            "frames": output.frames.len(),
            "gif": output.gif.display().to_string(),
        })
    );
    Ok(())
}
