//! PSNR and SSIM against scikit-image.

mod common;

use common::{ErrorTracker, STATISTIC_TOLERANCE, load_cases};
use pelican_stats::{ImageRef, psnr, psnr_rgb8, ssim, ssim_rgb8};
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    name: String,
    kind: String,
    width: usize,
    height: usize,
    channels: usize,
    reference: Vec<f64>,
    test: Vec<f64>,
    data_range: f64,
    psnr: f64,
    ssim: f64,
}

fn as_u8(values: &[f64]) -> Vec<u8> {
    values
        .iter()
        .map(|&v| u8::try_from(v as i64).expect("rgb8 fixture value in 0..=255"))
        .collect()
}

#[test]
fn psnr_and_ssim_match_scikit_image() {
    let cases: Vec<Case> = load_cases("image_quality.json");
    let mut psnr_tr = ErrorTracker::new("psnr (dB)", STATISTIC_TOLERANCE);
    let mut ssim_tr = ErrorTracker::new("ssim", STATISTIC_TOLERANCE);
    for case in &cases {
        let (p, s) = match case.kind.as_str() {
            "rgb8" => {
                let (a, b) = (as_u8(&case.reference), as_u8(&case.test));
                assert_eq!(case.channels, 3);
                (
                    psnr_rgb8(&a, &b, case.width, case.height).unwrap(),
                    ssim_rgb8(&a, &b, case.width, case.height).unwrap(),
                )
            }
            "f32" => {
                let a: Vec<f32> = case.reference.iter().map(|&v| v as f32).collect();
                let b: Vec<f32> = case.test.iter().map(|&v| v as f32).collect();
                let ra = ImageRef::new(&a, case.width, case.height, case.channels).unwrap();
                let rb = ImageRef::new(&b, case.width, case.height, case.channels).unwrap();
                (
                    psnr(ra, rb, case.data_range).unwrap(),
                    ssim(ra, rb, case.data_range).unwrap(),
                )
            }
            other => panic!("{}: unknown kind {other}", case.name),
        };
        psnr_tr.check(&case.name, p, case.psnr);
        ssim_tr.check(&case.name, s, case.ssim);
    }
    println!("image fixture cases: {}", cases.len());
    psnr_tr.report();
    ssim_tr.report();
}
