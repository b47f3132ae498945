//! Patch tokenizer: Wan interface, PCA fit, round trip (report Sec. 3.1; notes Sec. 7).
#![cfg(feature = "world-model")]

use candle_core::{Device, Tensor};
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::tokenizer::{PatchTokenizer, VideoTokenizer};

/// Smooth synthetic clips: a coloured disc moving over a gradient background.
fn clip(seed: usize, frames: usize, h: usize, w: usize) -> Tensor {
    let mut v = vec![0f32; 3 * frames * h * w];
    for t in 0..frames {
        let cx = (seed * 7 % w) as f32 + t as f32 * 0.8;
        let cy = (seed * 5 % h) as f32 + t as f32 * 0.5;
        for y in 0..h {
            for x in 0..w {
                let d2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                let disc = (-d2 / 30.0).exp();
                for c in 0..3 {
                    let bg = (x as f32 / w as f32) * 0.5 - 0.25 + c as f32 * 0.1
                        - (y as f32 / h as f32) * 0.3;
                    let col = [0.9, -0.6, 0.3][(c + seed) % 3];
                    v[((c * frames + t) * h + y) * w + x] = bg * (1.0 - disc) + col * disc;
                }
            }
        }
    }
    Tensor::from_vec(v, (1, 3, frames, h, w), &Device::Cpu).expect("clip")
}

fn psnr(a: &Tensor, b: &Tensor) -> f64 {
    let mse = (a - b)
        .unwrap()
        .sqr()
        .unwrap()
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap() as f64;
    // signal range [-1, 1] => peak-to-peak 2
    10.0 * (4.0 / mse.max(1e-12)).log10()
}

#[test]
fn patch_tokenizer_has_the_wan_shapes_and_round_trips() {
    let train: Vec<Tensor> = (0..6).map(|s| clip(s, 9, 32, 32)).collect();
    let tok = PatchTokenizer::fit(PatchTokenizerConfig::default(), &train).expect("fit");
    let video = clip(11, 9, 32, 32);
    let z = tok.encode(&video).expect("encode");
    assert_eq!(z.dims(), &[1, 16, 3, 4, 4]);
    let back = tok.decode(&z).expect("decode");
    assert_eq!(back.dims(), video.dims());
    let p = psnr(&back, &video);
    println!("patch tokenizer round trip: {p:.1} dB PSNR (16 channels)");
    assert!(p > 25.0, "16-channel PCA round trip PSNR {p:.1} dB");
    // Fewer channels reconstruct worse: the components carry the signal.
    let small = PatchTokenizer::fit(
        PatchTokenizerConfig {
            latent_channels: 2,
            ..Default::default()
        },
        &train,
    )
    .expect("fit");
    let p2 = psnr(
        &small.decode(&small.encode(&video).unwrap()).unwrap(),
        &video,
    );
    assert!(
        p2 < p - 1.0,
        "2 channels {p2:.1} dB vs 16 channels {p:.1} dB"
    );
    // Latents of the fit data are normalised per channel.
    let zt = tok.encode(&Tensor::cat(&train, 0).unwrap()).unwrap();
    let m = zt.mean_all().unwrap().to_scalar::<f32>().unwrap();
    let sd = zt
        .sqr()
        .unwrap()
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
        .sqrt();
    assert!(
        m.abs() < 1e-3 && (sd - 1.0).abs() < 1e-2,
        "mean {m} rms {sd}"
    );
}

#[test]
fn full_rank_pca_is_lossless_and_the_first_latent_depends_on_frame_zero_only() {
    let cfg = PatchTokenizerConfig {
        latent_channels: 4 * 3 * 2 * 2,
        temporal_factor: 4,
        spatial_factor: 2,
    };
    let train: Vec<Tensor> = (0..8).map(|s| clip(s, 5, 8, 8)).collect();
    let tok = PatchTokenizer::fit(cfg, &train).expect("fit");
    let video = clip(3, 5, 8, 8);
    let back = tok.decode(&tok.encode(&video).unwrap()).unwrap();
    let d = (back - &video)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(d < 1e-4, "full-rank reconstruction error {d}");
    // Changing frames 1.. leaves latent frame 0 unchanged (causal grouping).
    let other = Tensor::cat(
        &[
            video.narrow(2, 0, 1).unwrap(),
            clip(9, 5, 8, 8).narrow(2, 1, 4).unwrap(),
        ],
        2,
    )
    .unwrap();
    let z1 = tok.encode(&video).unwrap();
    let z2 = tok.encode(&other).unwrap();
    let d0 = (z1.narrow(2, 0, 1).unwrap() - z2.narrow(2, 0, 1).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert_eq!(d0, 0.0);
}

#[test]
fn patch_tokenizer_saves_loads_and_rejects_bad_shapes() {
    let train: Vec<Tensor> = (0..3).map(|s| clip(s, 5, 16, 16)).collect();
    let tok = PatchTokenizer::fit(PatchTokenizerConfig::default(), &train).expect("fit");
    let dir = tempfile::tempdir().unwrap();
    tok.save(dir.path()).unwrap();
    let back = PatchTokenizer::load(dir.path(), &Device::Cpu).unwrap();
    let boxed = pelican_models::tokenizer::load_tokenizer(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(boxed.latent_channels(), 16);
    let err = pelican_models::tokenizer::load_tokenizer(&dir.path().join("missing"), &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("tokenizer"), "{err}");
    let v = clip(5, 5, 16, 16);
    let a = tok.encode(&v).unwrap();
    let b = back.encode(&v).unwrap();
    assert_eq!(
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
        0.0
    );
    let err = tok.encode(&clip(5, 6, 16, 16)).unwrap_err().to_string();
    assert!(err.contains("video") && err.contains("6 frames"), "{err}");
    let err = tok.encode(&clip(5, 5, 12, 16)).unwrap_err().to_string();
    assert!(err.contains("not divisible by 8"), "{err}");
}
