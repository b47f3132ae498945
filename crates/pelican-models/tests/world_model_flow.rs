//! Flow matching, sampler, MoE router and causal schedule (report Sec. 3.1, 3.3, 3.4).
#![cfg(feature = "world-model")]

mod world_model_common;

use candle_core::{Device, Tensor};
use pelican_models::world_model::causal::{SlotLayout, SlotRole, student_sigmas};
use pelican_models::world_model::flow::{
    euler_integrate, euler_sigmas, flow_batch, flow_loss, randn, shift_sigma,
};
use pelican_models::world_model::moe::{Moe, routed_ramp};
use pelican_models::world_model::{MoeConfig, Params};
use world_model_common::*;

/// Exact velocity `E[eps - x0 | x_sigma]` for `x0 ~ N(mu, s^2)` on the linear path.
fn gaussian_velocity(x: &Tensor, sigma: f64, mu: f64, s: f64) -> Tensor {
    let a = 1.0 - sigma;
    let var = a * a * s * s + sigma * sigma;
    let centred = x.affine(1.0, -a * mu).expect("centre");
    // E[eps|x] = sigma / var * (x - a mu); E[x0|x] = mu + a s^2 / var * (x - a mu)
    centred
        .affine((sigma - a * s * s) / var, -mu)
        .expect("velocity")
}

#[test]
fn euler_sampler_with_shift_recovers_a_known_gaussian() {
    let (mu, s) = (1.5, 0.5);
    let n = 20_000;
    let noise = randn(&mut rng(1), &[n], &Device::Cpu).expect("noise");
    let moments = |steps: usize, shift: f64| -> (f64, f64) {
        let sigmas = euler_sigmas(steps, shift);
        assert_eq!(sigmas.len(), steps + 1);
        assert!((sigmas[0] - 1.0).abs() < 1e-12 && sigmas[steps] == 0.0);
        let x = euler_integrate(
            &noise,
            &sigmas,
            |x, sg| Ok(gaussian_velocity(x, sg, mu, s)),
            |_| Ok(()),
        )
        .expect("sample");
        let v = x.to_vec1::<f32>().expect("vec");
        let mean = v.iter().map(|&a| a as f64).sum::<f64>() / n as f64;
        let var = v.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / n as f64;
        (mean, var.sqrt())
    };
    // Euler is first order: the default 35 shift-5 steps shrink the spread by ~12% on this
    // narrow target (std 0.44 for 0.5), and the error vanishes as the grid is refined.
    let mut last_err = f64::INFINITY;
    for steps in [35, 100, 400] {
        let (mean, std) = moments(steps, 5.0);
        assert!((mean - mu).abs() < 0.02, "steps {steps}: mean {mean}");
        let err = (std - s).abs();
        assert!(
            err < last_err,
            "steps {steps}: std error {err} did not shrink from {last_err}"
        );
        last_err = err;
    }
    assert!(last_err < 0.01, "400 steps: std error {last_err}");
    let (_, std35) = moments(35, 5.0);
    assert!((std35 - s).abs() < 0.07, "35 steps: std {std35}");
    // With the wrong (zero) velocity the sampler stays at the noise: the test can fail.
    let x = euler_integrate(
        &noise,
        &euler_sigmas(35, 5.0),
        |x, _| Ok(x.zeros_like()?),
        |_| Ok(()),
    )
    .expect("sample");
    let mean = x.mean_all().expect("m").to_scalar::<f32>().expect("s");
    assert!((mean as f64 - mu).abs() > 1.0);
}

#[test]
fn flow_batch_keeps_the_conditioning_frame_clean_and_scores_targets_only() {
    let clean = randn(&mut rng(2), &[2, 3, 4, 2, 2], &Device::Cpu).expect("x0");
    let noise = randn(&mut rng(3), &[2, 3, 4, 2, 2], &Device::Cpu).expect("eps");
    let b = flow_batch(&clean, 1, &[0.25, 1.0], &noise).expect("batch");
    assert_eq!(
        max_abs_diff(
            &b.latents.narrow(2, 0, 1).unwrap(),
            &clean.narrow(2, 0, 1).unwrap()
        ),
        0.0
    );
    let want = (clean
        .narrow(0, 0, 1)
        .unwrap()
        .narrow(2, 1, 3)
        .unwrap()
        .affine(0.75, 0.0)
        .unwrap()
        + noise
            .narrow(0, 0, 1)
            .unwrap()
            .narrow(2, 1, 3)
            .unwrap()
            .affine(0.25, 0.0)
            .unwrap())
    .unwrap();
    assert!(
        max_abs_diff(
            &b.latents.narrow(0, 0, 1).unwrap().narrow(2, 1, 3).unwrap(),
            &want
        ) < 1e-6
    );
    assert_eq!(
        b.sigma.to_vec2::<f32>().unwrap(),
        vec![vec![0.0, 0.25, 0.25, 0.25], vec![0.0, 1.0, 1.0, 1.0]]
    );
    // A prediction that is wrong only on the conditioning frame has zero loss.
    let mut pred = b.target.clone();
    let junk = Tensor::ones((2, 3, 1, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
    pred = Tensor::cat(&[&junk, &pred.narrow(2, 1, 3).unwrap()], 2).unwrap();
    assert!(
        flow_loss(&pred, &b.target, &b.loss_mask)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            < 1e-12
    );
    let off = (pred + 1.0).unwrap();
    let l = flow_loss(&off, &b.target, &b.loss_mask)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(
        (l - 1.0).abs() < 1e-5,
        "unit offset on targets gives MSE 1, got {l}"
    );
}

#[test]
fn student_schedule_is_the_shift_5_warp_of_four_steps() {
    let s = student_sigmas();
    let want = [1.0, 0.9375, 0.833_333_333_333_333_4, 0.625];
    for (a, b) in s.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{s:?}");
    }
    assert!((shift_sigma(0.5, 5.0) - 5.0 / 6.0).abs() < 1e-12);
}

#[test]
fn teacher_forcing_mask_follows_the_block_causal_rules() {
    let layout = SlotLayout::teacher_forcing(3, 1);
    assert_eq!(layout.positions, vec![0, 1, 2, 1, 2]);
    assert_eq!(layout.roles[3], SlotRole::Noisy);
    let m = layout
        .mask(1, None, &Device::Cpu)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let vis = |q: usize, k: usize| m[q][k] == 0.0;
    // clean slot 1 sees clean 0, 1, not clean 2, not noisy copies
    assert!(vis(1, 0) && vis(1, 1) && !vis(1, 2) && !vis(1, 3));
    // noisy copy of frame 2 (slot 4) sees clean 0 and 1, itself, not clean 2 or noisy 1
    assert!(vis(4, 0) && vis(4, 1) && vis(4, 4) && !vis(4, 2) && !vis(4, 3));
}

fn tiny_moe(seed: u64) -> Moe {
    let cfg = MoeConfig {
        num_shared: 1,
        num_routed: 8,
        top_k: 2,
        expert_hidden: 8,
        route_scale: 2.5,
        bias_update_rate: 1e-3,
        aux_loss_weight: 1e-3,
        routed_ramp_steps: 10,
    };
    Moe::new(&Params::new(seed, &Device::Cpu).pp("moe"), 16, &cfg).expect("moe")
}

#[test]
fn router_weights_sum_to_kappa_and_the_bias_changes_selection_only() {
    let moe = tiny_moe(4);
    let u = randn(&mut rng(5), &[64, 16], &Device::Cpu).unwrap();
    let r = moe.route(&u).unwrap();
    let w = r.weights.to_vec2::<f32>().unwrap();
    let rho = r.affinities.to_vec2::<f32>().unwrap();
    for (n, row) in w.iter().enumerate() {
        let sum: f32 = row.iter().sum();
        assert!((sum - 2.5).abs() < 1e-5, "token {n}: weights sum to {sum}");
        assert_eq!(row.iter().filter(|&&x| x > 0.0).count(), 2);
        // Without bias the top-2 affinities are chosen.
        let mut order: Vec<usize> = (0..8).collect();
        order.sort_by(|&a, &b| rho[n][b].total_cmp(&rho[n][a]));
        let mut sel = r.selected[n].clone();
        sel.sort();
        let mut top: Vec<u32> = order[..2].iter().map(|&i| i as u32).collect();
        top.sort();
        assert_eq!(sel, top);
    }
    // A bias larger than any affinity gap on experts 6 and 7 forces the choice; weights use the unbiased affinities.
    moe.update_bias(&[0; 8]).unwrap(); // counts all equal: no change
    assert_eq!(moe.selection_bias().to_vec1::<f32>().unwrap(), vec![0.0; 8]);
    set_bias(&moe);
    let rb = moe.route(&u).unwrap();
    assert!(
        max_abs_diff(&rb.affinities, &r.affinities) == 0.0,
        "bias must not change affinities"
    );
    let wb = rb.weights.to_vec2::<f32>().unwrap();
    for n in 0..64 {
        let mut sel = rb.selected[n].clone();
        sel.sort();
        assert_eq!(sel, vec![6, 7]);
        let denom = rho[n][6] + rho[n][7];
        assert!((wb[n][6] - 2.5 * rho[n][6] / denom).abs() < 1e-5);
        assert!((wb[n][7] - 2.5 * rho[n][7] / denom).abs() < 1e-5);
    }
}

fn set_bias(moe: &Moe) {
    // The selection bias is a non-gradient buffer driven by the sign update: report experts 6
    // and 7 as under-used (0 tokens) and the rest as over-used for 2500 steps of rate 1e-3.
    for _ in 0..2_500 {
        moe.update_bias(&[100, 100, 100, 100, 100, 100, 0, 0])
            .unwrap();
    }
    let cur = moe.selection_bias().to_vec1::<f32>().unwrap();
    assert!(
        (cur[6] - 2.5).abs() < 1e-3 && (cur[0] + 2.5).abs() < 1e-3,
        "bias after updates: {cur:?}"
    );
}

#[test]
fn moe_output_is_shared_plus_ramped_routed_branch() {
    let moe = tiny_moe(6);
    let u = randn(&mut rng(7), &[40, 16], &Device::Cpu).unwrap();
    let (y0, s0) = moe.forward(&u, 0.0).unwrap();
    let (y1, s1) = moe.forward(&u, 1.0).unwrap();
    let (yh, _) = moe.forward(&u, 0.5).unwrap();
    // Linear in s_r: y(0.5) = (y(0) + y(1)) / 2.
    let mid = ((&y0 + &y1).unwrap() * 0.5).unwrap();
    assert!(max_abs_diff(&yh, &mid) < 1e-5);
    assert!(max_abs_diff(&y0, &y1) > 1e-3);
    assert_eq!(s0.counts.iter().sum::<u64>(), 80);
    assert_eq!(s0.counts, s1.counts);
    // Balance term N_r sum f_i P_i: equals 1 when routing is perfectly uniform, >= 0 always.
    let bt = s1.balance_term.to_scalar::<f32>().unwrap();
    assert!(bt > 0.0 && bt < 8.0, "{bt}");
    assert_eq!(routed_ramp(0, 2000), 0.0);
    assert_eq!(routed_ramp(1000, 2000), 0.5);
    assert_eq!(routed_ramp(5000, 2000), 1.0);
}

#[test]
fn dense_and_sparse_expert_dispatch_agree_in_value_and_gradient() {
    use pelican_models::world_model::moe::Dispatch;
    let moe = tiny_moe(8);
    let u = candle_core::Var::from_tensor(&randn(&mut rng(9), &[50, 16], &Device::Cpu).unwrap())
        .unwrap();
    let w = randn(&mut rng(10), &[50, 16], &Device::Cpu).unwrap();
    let (ys, _) = moe
        .forward_with(u.as_tensor(), 0.7, Dispatch::Sparse)
        .unwrap();
    let (yd, _) = moe
        .forward_with(u.as_tensor(), 0.7, Dispatch::Dense)
        .unwrap();
    assert!(max_abs_diff(&ys, &yd) < 1e-5);
    let gs = (ys * &w).unwrap().sum_all().unwrap().backward().unwrap();
    let gd = (yd * &w).unwrap().sum_all().unwrap().backward().unwrap();
    assert!(
        max_abs_diff(
            gs.get(u.as_tensor()).unwrap(),
            gd.get(u.as_tensor()).unwrap()
        ) < 1e-5
    );
}
