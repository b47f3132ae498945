//! Projection parity against cv2.projectPoints (fixtures made by
//! tools/fixtures/embodiment/make_camera_fixtures.py): pixels to 1e-6 px, points behind the
//! camera reported as None.

use pelican_embodiment::Camera;
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    camera: serde_json::Value,
    points: Vec<[f64; 3]>,
    pixels: Vec<Option<[f64; 2]>>,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

#[test]
fn projection_matches_opencv_to_1e6_px() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/camera_opencv.json"
    );
    let fixture: Fixture =
        serde_json::from_str(&std::fs::read_to_string(path).expect("fixture")).expect("json");
    let mut worst = 0.0f64;
    let (mut distorted, mut behind) = (0, 0);
    for (c, case) in fixture.cases.iter().enumerate() {
        let camera: Camera = serde_json::from_value(case.camera.clone()).expect("camera");
        distorted += usize::from(camera.spec().distortion.is_some());
        let got = camera.project(&case.points);
        assert_eq!(got.len(), case.pixels.len());
        for (i, (g, e)) in got.iter().zip(&case.pixels).enumerate() {
            match (g, e) {
                (Some(g), Some(e)) => {
                    let err = (g[0] - e[0]).abs().max((g[1] - e[1]).abs());
                    worst = worst.max(err);
                    assert!(err < 1e-6, "case {c} point {i}: {g:?} vs {e:?}");
                }
                (None, None) => behind += 1,
                (g, e) => panic!("case {c} point {i}: got {g:?}, expected {e:?}"),
            }
        }
    }
    assert!(
        distorted >= 4 && behind >= 12,
        "fixture covers distortion and points behind"
    );
    println!("camera parity max |error| {worst:.3e} px");
}

fn spec(t_cam: Vec<f64>) -> serde_json::Value {
    serde_json::json!({"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480, "T_cam": t_cam})
}

fn identity() -> Vec<f64> {
    vec![
        1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ]
}

#[test]
fn invalid_cameras_name_the_field() {
    let mut bad = spec(identity());
    bad["fx"] = serde_json::json!(-1.0);
    let err = serde_json::from_value::<Camera>(bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("fx"), "{err}");
    let mut t = identity();
    t[0] = 2.0;
    let err = serde_json::from_value::<Camera>(spec(t))
        .unwrap_err()
        .to_string();
    assert!(err.contains("T_cam"), "{err}");
    let err = serde_json::from_value::<Camera>(spec(vec![0.0; 12]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("T_cam") && err.contains("16"), "{err}");
    let mut bad = spec(identity());
    bad["distortion"] = serde_json::json!([0.1, 0.2]);
    let err = serde_json::from_value::<Camera>(bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("distortion"), "{err}");
}

#[test]
fn pinhole_projection_and_behind_points() {
    let camera: Camera = serde_json::from_value(spec(identity())).expect("camera");
    let got = camera.project(&[
        [0.0, 0.0, 2.0],
        [0.2, -0.1, 1.0],
        [0.0, 0.0, -1.0],
        [1.0, 0.0, 0.0],
    ]);
    assert_eq!(got[0], Some([320.0, 240.0]));
    assert_eq!(got[1], Some([420.0, 190.0]));
    assert_eq!(got[2], None);
    assert_eq!(got[3], None);
    // round trip of the wire form
    let back: Camera =
        serde_json::from_value(serde_json::to_value(&camera).expect("ser")).expect("de");
    assert_eq!(back, camera);
}
