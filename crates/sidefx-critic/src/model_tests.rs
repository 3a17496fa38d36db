use crate::model::{CriticConfig, HeadKind, ModelInput, PrefixLayout, text_ids};
use crate::stem::CameraStem;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};

fn rand_vec(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn batch(cfg: &CriticConfig, b: usize, seed: u64, device: &Device) -> ModelInput {
    let s = cfg.image_size;
    let text: Vec<i64> = (0..b)
        .flat_map(|i| text_ids(&format!("put block {i} in the zone"), cfg.text_len))
        .collect();
    ModelInput {
        camera_features: None,
        images: Tensor::from_data(
            TensorData::new(rand_vec(b * 2 * 3 * s * s, seed, 0.0, 1.0), [b, 2, 3, s, s]),
            device,
        ),
        text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, cfg.text_len]), device),
        state: Tensor::from_data(
            TensorData::new(rand_vec(b * 7, seed + 1, -1.0, 1.0), [b, 7]),
            device,
        ),
        actions: Tensor::from_data(
            TensorData::new(
                rand_vec(b * cfg.horizon * 7, seed + 2, -1.0, 1.0),
                [b, cfg.horizon, 7],
            ),
            device,
        ),
        environment: None,
    }
}

fn noise(b: usize, h: usize, seed: u64, device: &Device) -> Tensor<2> {
    Tensor::from_data(
        TensorData::new(rand_vec(b * h, seed, -2.0, 2.0), [b, h]),
        device,
    )
}

fn vals(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn vals2(t: Tensor<4>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn scores_have_one_value_per_action_in_unit_range() {
    let device = Device::flex();
    for head in [HeadKind::Flow, HeadKind::Bce] {
        let cfg = CriticConfig::tiny(head);
        let critic = cfg.init(&device);
        let x = batch(&cfg, 3, 1, &device);
        let s = critic.scores(&x, noise(3, cfg.horizon, 9, &device));
        assert_eq!(s.dims(), [3, cfg.horizon]);
        assert!(vals(s).iter().all(|v| (0.0..=1.0).contains(v)));
    }
}

#[test]
fn the_flow_sampler_is_deterministic_under_fixed_noise() {
    let device = Device::flex();
    let cfg = CriticConfig::tiny(HeadKind::Flow);
    let critic = cfg.init(&device);
    let x = batch(&cfg, 2, 2, &device);
    let a = vals(critic.scores(&x, noise(2, cfg.horizon, 5, &device)));
    let b = vals(critic.scores(&x, noise(2, cfg.horizon, 5, &device)));
    assert_eq!(a, b);
    // the velocity field is not zero: other noise, other raw trajectory
    let prefix = critic.encode(&x);
    let t = Tensor::<1>::full([2], 0.5, &device);
    let v1 = vals(critic.velocity(&prefix, noise(2, cfg.horizon, 5, &device), t.clone()));
    let v2 = vals(critic.velocity(&prefix, noise(2, cfg.horizon, 6, &device), t));
    assert_ne!(v1, v2);
}

#[test]
fn a_scene_only_critic_ignores_the_actions_and_the_full_one_does_not() {
    let device = Device::flex();
    for conditioned in [false, true] {
        let cfg = CriticConfig::tiny(HeadKind::Bce).with_action_conditioning(conditioned);
        let critic = cfg.init(&device);
        let x = batch(&cfg, 1, 3, &device);
        let mut y = x.clone();
        y.actions = y.actions.clone() * 0.0 + 0.7;
        let n = noise(1, cfg.horizon, 1, &device);
        let same = vals(critic.scores(&x, n.clone())) == vals(critic.scores(&y, n));
        assert_eq!(same, !conditioned, "action_conditioning = {conditioned}");
    }
}

#[test]
fn every_critic_parameter_receives_a_gradient_from_the_flow_loss() {
    for stem in [
        CameraStem::Patches,
        CameraStem::Conv,
        CameraStem::ConvCoords,
    ] {
        every_parameter_gets_a_gradient(CriticConfig::tiny(HeadKind::Flow).with_camera_stem(stem));
    }
    every_parameter_gets_a_gradient(
        CriticConfig::tiny(HeadKind::Flow)
            .with_action_patch(5)
            .with_suffix_patch(5),
    );
}

#[test]
fn a_stem_with_coordinates_sees_each_pixels_column_and_row() {
    let device = Device::flex();
    let pixels: Vec<f32> = (0..2 * 3 * 4 * 8).map(|i| i as f32 / 100.0).collect();
    let images = Tensor::<4>::from_data(TensorData::new(pixels.clone(), [2, 3, 4, 8]), &device);
    let x = crate::stem::with_coordinates(images);
    assert_eq!(x.dims(), [2, 5, 4, 8]);
    let v = vals2(x);
    let at = |n: usize, c: usize, r: usize, col: usize| v[((n * 5 + c) * 4 + r) * 8 + col];
    // The colours untouched; then the column and the row, in [-1, 1] at
    // the pixels' centres, the same for every image.
    assert_eq!(at(1, 2, 3, 7), pixels[((3 + 2) * 4 + 3) * 8 + 7]);
    for n in 0..2 {
        assert_eq!((at(n, 3, 2, 0), at(n, 3, 2, 7)), (-0.875, 0.875));
        assert_eq!((at(n, 4, 0, 5), at(n, 4, 3, 5)), (-0.75, 0.75));
    }
    // A stem with them takes five channels in and has more to train.
    let count =
        |coords: bool| burn::module::Module::num_params(&crate::stem::init(8, 16, coords, &device));
    assert_eq!(count(true) - count(false), 2 * 16 * 3 * 3);
}

#[test]
fn an_action_patch_tokens_consecutive_actions_and_scores_each_action() {
    let device = Device::flex();
    let cfg = CriticConfig::tiny(HeadKind::Flow).with_action_patch(5);
    assert_eq!(cfg.action_tokens(), cfg.horizon / 5);
    let critic = cfg.init(&device);
    let x = batch(&cfg, 1, 6, &device);
    // Action 7 lies in token 1 (actions 5..10): only that token moves.
    let mut y = x.clone();
    let bumped = y.actions.clone().narrow(1, 7, 1) + 0.5;
    y.actions = y.actions.slice_assign([0..1, 7..8, 0..7], bumped);
    let (a, b) = (critic.action_tokens(&x), critic.action_tokens(&y));
    assert_eq!(a.dims(), [1, cfg.horizon / 5, cfg.d_model()]);
    let differs: Vec<bool> = (0..cfg.horizon / 5)
        .map(|j| {
            vals(a.clone().narrow(1, j, 1).squeeze_dim(0))
                != vals(b.clone().narrow(1, j, 1).squeeze_dim(0))
        })
        .collect();
    assert_eq!(differs.iter().position(|d| *d), Some(1), "{differs:?}");
    assert_eq!(differs.iter().filter(|d| **d).count(), 1, "{differs:?}");
}

#[test]
fn a_suffix_patch_still_scores_each_action() {
    let device = Device::flex();
    for head in [HeadKind::Flow, HeadKind::Bce] {
        let cfg = CriticConfig::tiny(head).with_suffix_patch(5);
        assert_eq!(cfg.suffix_tokens(), cfg.horizon / 5);
        let critic = cfg.init(&device);
        let x = batch(&cfg, 2, 6, &device);
        let s = critic.scores(&x, noise(2, cfg.horizon, 3, &device));
        assert_eq!(s.dims(), [2, cfg.horizon]);
        // Each action its own score, not one per token.
        let s = vals(s);
        assert!(
            s.chunks(5).any(|t| t.iter().any(|v| *v != t[0])),
            "{head:?}: {s:?}"
        );
    }
}

#[test]
#[should_panic(expected = "not a multiple of the suffix patch 7")]
fn a_patch_must_divide_the_horizon() {
    CriticConfig::tiny(HeadKind::Flow)
        .with_suffix_patch(7)
        .init(&Device::flex());
}

#[test]
fn a_conv_stem_critic_reads_its_cameras() {
    let device = Device::flex();
    let cfg = CriticConfig::tiny(HeadKind::Bce).with_camera_stem(CameraStem::Conv);
    let critic = cfg.init(&device);
    let obs = critic.obs.as_ref().unwrap();
    assert!(obs.patch.is_none() && obs.conv.is_some());
    let x = batch(&cfg, 2, 3, &device);
    let mut y = x.clone();
    y.images = y.images.clone().flip([4]);
    let n = noise(2, cfg.horizon, 1, &device);
    let (a, b) = (
        vals(critic.scores(&x, n.clone())),
        vals(critic.scores(&y, n)),
    );
    assert_eq!(a.len(), 2 * cfg.horizon);
    assert!(a.iter().all(|v| (0.0..=1.0).contains(v)));
    assert_ne!(a, b, "mirrored cameras, other scores");
}

fn every_parameter_gets_a_gradient(cfg: CriticConfig) {
    let device = Device::flex().autodiff();
    let critic = cfg.init(&device);
    let x = batch(&cfg, 2, 4, &device);
    let h = cfg.horizon;
    let y = Tensor::<2>::from_data(
        TensorData::new(
            (0..2 * h)
                .map(|i| (i % 3 == 0) as i32 as f32)
                .collect::<Vec<_>>(),
            [2, h],
        ),
        &device,
    );
    let mask = y.ones_like();
    let t = Tensor::<1>::from_floats([0.3, 0.8], &device);
    let loss = critic.loss(&x, y, mask, noise(2, h, 8, &device), t, 1.0);
    let grads = loss.backward();
    let m = crate::grads::coverage(&critic, &grads);
    assert!(m.total > 20);
    assert!(
        m.missing.is_empty(),
        "{} of {} parameters got no gradient: {:?}",
        m.missing.len(),
        m.total,
        m.missing
    );
}

#[test]
fn the_bce_loss_is_stable_and_weighs_positives() {
    let device = Device::flex();
    let cfg = CriticConfig::tiny(HeadKind::Bce);
    let critic = cfg.init(&device);
    let x = batch(&cfg, 1, 5, &device);
    let h = cfg.horizon;
    let ones = Tensor::<2>::ones([1, h], &device);
    let n = noise(1, h, 1, &device);
    let t = Tensor::<1>::zeros([1], &device);
    let l1 = critic
        .loss(&x, ones.clone(), ones.clone(), n.clone(), t.clone(), 1.0)
        .into_scalar::<f32>();
    let l3 = critic
        .loss(&x, ones.clone(), ones.clone(), n, t, 3.0)
        .into_scalar::<f32>();
    assert!(l1.is_finite() && l1 > 0.0);
    assert!((l3 - 3.0 * l1).abs() < 1e-4 * l3.max(1.0), "{l1} {l3}");
}

#[test]
fn candidates_share_the_observation_and_match_one_by_one_scoring() {
    let device = Device::flex();
    use crate::model::PrefixLayout;
    for (conditioned, layout, patch) in [
        (true, PrefixLayout::Joint, (1, 1)),
        (false, PrefixLayout::Joint, (1, 1)),
        (true, PrefixLayout::Staged, (1, 1)),
        (true, PrefixLayout::Joint, (5, 5)),
        (true, PrefixLayout::Staged, (1, 5)),
        (false, PrefixLayout::Joint, (1, 10)),
    ] {
        let cfg = CriticConfig::tiny(HeadKind::Flow)
            .with_action_conditioning(conditioned)
            .with_prefix_layout(layout)
            .with_action_patch(patch.0)
            .with_suffix_patch(patch.1);
        let critic = cfg.init(&device);
        let obs = batch(&cfg, 1, 7, &device);
        let k = 3;
        let cands = batch(&cfg, k, 8, &device).actions;
        let n = noise(k, cfg.horizon, 2, &device);
        let all = vals(critic.score_candidates(&obs, cands.clone(), n.clone()));
        for i in 0..k {
            let mut one = obs.clone();
            one.actions = cands.clone().narrow(0, i, 1);
            let s = vals(critic.scores(&one, n.clone().narrow(0, i, 1)));
            let h = cfg.horizon;
            let worst = s
                .iter()
                .zip(&all[i * h..(i + 1) * h])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-5,
                "candidate {i} (conditioned {conditioned}, {layout:?}, patches {patch:?}): {worst}"
            );
        }
    }
}

#[test]
fn bad_inputs_are_named() {
    use crate::input::InputError;
    let device = Device::flex();
    let cfg = CriticConfig::tiny(HeadKind::Flow);
    let good = batch(&cfg, 2, 1, &device);
    assert_eq!(cfg.check(&good), Ok(()));
    let mut short = good.clone();
    short.actions = short.actions.narrow(1, 0, cfg.horizon - 1);
    assert!(matches!(
        cfg.check(&short),
        Err(InputError::Shape {
            field: "actions",
            ..
        })
    ));
    let mut small = good.clone();
    small.images = small.images.narrow(3, 0, cfg.image_size - 1);
    assert!(matches!(
        cfg.check(&small),
        Err(InputError::Shape {
            field: "images",
            ..
        })
    ));
    let mut one_cam = good.clone();
    one_cam.images = one_cam.images.narrow(1, 0, 1);
    assert!(matches!(
        cfg.check(&one_cam),
        Err(InputError::Shape {
            field: "images",
            ..
        })
    ));
    let mut nan = good.clone();
    let mut s = nan.state.to_data().try_to_vec::<f32>().unwrap();
    s[9] = f32::NAN;
    nan.state = Tensor::from_data(TensorData::new(s, [2, 7]), &device);
    let e = cfg.check(&nan).unwrap_err();
    assert!(matches!(
        e,
        InputError::NotFinite {
            field: "state",
            index: 9,
            ..
        }
    ));
    assert!(e.to_string().contains("state"));
    let mut nan_a = good;
    nan_a.actions = nan_a.actions.clone() / 0.0;
    assert!(matches!(
        cfg.check(&nan_a),
        Err(InputError::NotFinite {
            field: "actions",
            ..
        })
    ));
}

#[test]
fn the_cached_flow_sampler_equals_recomputing_the_prefix_at_every_step() {
    let device = Device::flex();
    for (conditioning, predicts_score, patch) in [
        (true, false, (1, 1)),
        (false, false, (1, 1)),
        (true, true, (1, 1)),
        (true, false, (5, 1)),
        (true, false, (2, 5)),
    ] {
        let mut cfg = CriticConfig::tiny(HeadKind::Flow)
            .with_flow_predicts_score(predicts_score)
            .with_action_patch(patch.0)
            .with_suffix_patch(patch.1);
        cfg.action_conditioning = conditioning;
        let mut critic = cfg.init(&device);
        // A small output layer and noise inside (0, 1) keep the result off
        // the clamp, so the comparison sees the integrated values themselves.
        let out = critic.out.as_mut().unwrap();
        out.weight = burn::module::Param::from_tensor(out.weight.val() * 0.05);
        if predicts_score {
            // ŷ near 0.5: the last Euler step lands on it
            out.bias = Some(burn::module::Param::from_tensor(Tensor::full(
                [1],
                0.5,
                &device,
            )));
        }
        let x = batch(&cfg, 2, 4, &device);
        let n = || {
            Tensor::<2>::from_data(
                TensorData::new(rand_vec(2 * cfg.horizon, 8, 0.3, 0.7), [2, cfg.horizon]),
                &device,
            )
        };
        let cached = vals(critic.scores(&x, n()));
        let full = vals(critic.scores_uncached(&x, n()));
        assert!(cached.iter().filter(|v| **v > 0.0 && **v < 1.0).count() > cached.len() / 2);
        for (a, b) in cached.iter().zip(&full) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}

#[test]
fn critics_initialised_on_many_threads_at_once_get_the_weights_of_a_sequential_initialisation() {
    use crate::checkpoint::{number_params, weights_of};
    use crate::seeding::seeded;
    let cfg = CriticConfig::tiny(HeadKind::Flow);
    let dev = Device::flex();
    let path = std::path::Path::new("in memory");
    let weights = |seed: u64| {
        let critic = seeded(&dev, seed, || number_params(cfg.init(&dev)));
        weights_of(path, &critic).unwrap()
    };
    let sequential: Vec<Vec<u8>> = (0..6).map(|i| weights(i % 3)).collect();
    assert_ne!(sequential[0], sequential[1], "seeds give different weights");
    assert_eq!(
        sequential[0], sequential[3],
        "a seed gives the same weights"
    );
    let parallel: Vec<Vec<u8>> = std::thread::scope(|s| {
        // Unseeded initialisations (as checkpoint loading does) race the seeded ones.
        let noise: Vec<_> = (0..3).map(|_| s.spawn(|| drop(cfg.init(&dev)))).collect();
        let seeded: Vec<_> = (0..6)
            .map(|i| {
                let weights = &weights;
                s.spawn(move || weights(i % 3))
            })
            .collect();
        noise.into_iter().for_each(|h| h.join().unwrap());
        seeded.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(
        parallel == sequential,
        "initialising at once changed the weights"
    );
}

#[test]
fn the_staged_layout_keeps_the_observation_blind_to_the_actions() {
    use crate::model::PrefixLayout;
    let device = Device::flex();
    let joint = CriticConfig::tiny(HeadKind::Flow);
    let staged = CriticConfig::tiny(HeadKind::Flow).with_prefix_layout(PrefixLayout::Staged);
    let (a, b) = (
        crate::seeding::seeded(&device, 4, || joint.init(&device)),
        crate::seeding::seeded(&device, 4, || staged.init(&device)),
    );
    let x = batch(&joint, 2, 3, &device);
    let n = noise(2, joint.horizon, 5, &device);
    // The same weights read differently: the layouts are different models.
    let (sa, sb) = (vals(a.scores(&x, n.clone())), vals(b.scores(&x, n.clone())));
    assert_ne!(sa, sb);
    // Staged: the observation's keys and values do not move with the actions.
    let mut y = x.clone();
    y.actions = y.actions.clone() * 0.5 + 0.3;
    let obs_part = |c: &crate::model::Critic, x: &ModelInput| {
        let p = c.encode(x);
        let n_obs = staged.prefix_len() - staged.horizon;
        // The last layer: the first one's keys see only the token itself.
        vals2(p.cache.layers.last().unwrap().k.clone().narrow(2, 0, n_obs))
    };
    assert_eq!(obs_part(&b, &x), obs_part(&b, &y));
    assert_ne!(obs_part(&a, &x), obs_part(&a, &y));
    // And the actions still matter.
    assert_ne!(vals(b.scores(&y, n)), sb);
}

#[test]
fn an_environment_target_reaches_the_camera_encoder_and_never_the_scores() {
    let device = Device::flex().autodiff();
    for (stem, layout) in [
        (CameraStem::Patches, PrefixLayout::Joint),
        (CameraStem::Conv, PrefixLayout::Staged),
    ] {
        let cfg = CriticConfig::tiny(HeadKind::Flow)
            .with_camera_stem(stem)
            .with_prefix_layout(layout)
            .with_aux_environment(6);
        let critic = crate::seeding::seeded(&device, 11, || cfg.init(&device));
        let bare = batch(&cfg, 2, 4, &device);
        let env =
            Tensor::<2>::from_data(TensorData::new(rand_vec(12, 7, -1.0, 1.0), [2, 6]), &device);
        let x = ModelInput {
            camera_features: None,
            environment: Some(env),
            ..bare.clone()
        };
        let h = cfg.horizon;
        let n = noise(2, h, 8, &device);
        assert_eq!(
            vals(critic.scores(&x, n.clone())),
            vals(critic.scores(&bare, n.clone())),
            "the critic never reads the target"
        );
        let y = Tensor::<2>::zeros([2, h], &device);
        let t = Tensor::<1>::from_floats([0.3, 0.8], &device);
        let loss = |c: &crate::model::Critic, x: &ModelInput, mask: Tensor<2>| {
            c.loss(x, y.clone(), mask, n.clone(), t.clone(), 1.0)
        };
        let one = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap()[0];
        let with = one(loss(&critic, &x, y.ones_like()));
        let without = one(loss(&critic, &bare, y.ones_like()));
        assert!(with > without, "{with} against {without}");
        let heavier = cfg.clone().with_aux_weight(3.0);
        let heavier = crate::seeding::seeded(&device, 11, || heavier.init(&device));
        let (w3, w0) = (
            one(loss(&heavier, &x, y.ones_like())),
            one(loss(&heavier, &bare, y.ones_like())),
        );
        assert!(((w3 - w0) - 3.0 * (with - without)).abs() < 1e-4 * w3.abs().max(1.0));
        // With every label masked out only the target trains: the camera
        // stem and its positions get gradients, the action expert does not.
        let grads = loss(&critic, &x, y.zeros_like()).backward();
        let reached = |p: &burn::module::Param<Tensor<2>>| {
            p.val().grad(&grads).is_some_and(|g| {
                g.into_data()
                    .try_to_vec::<f32>()
                    .unwrap()
                    .iter()
                    .any(|v| *v != 0.0)
            })
        };
        assert!(reached(&critic.aux.as_ref().unwrap().weight));
        assert!(reached(
            critic.obs.as_ref().unwrap().patch_pos.as_ref().unwrap()
        ));
        assert!(!reached(&critic.out.as_ref().unwrap().weight));
    }
}

#[test]
fn a_larger_camera_grows_the_prefix_and_its_position_table() {
    let device = Device::flex();
    let base = CriticConfig::tiny(HeadKind::Flow);
    let cfg = base.clone().with_image(32);
    assert_eq!(cfg.patches_per_camera(), 4 * base.patches_per_camera());
    assert_eq!(
        cfg.prefix_len() - base.prefix_len(),
        2 * 3 * base.patches_per_camera()
    );
    assert_eq!(
        cfg.backbone.block.attention.max_len,
        cfg.prefix_len() + cfg.horizon
    );
    let critic = cfg.init(&device);
    let s = critic.scores(
        &batch(&cfg, 2, 3, &device),
        noise(2, cfg.horizon, 5, &device),
    );
    assert_eq!(s.dims(), [2, cfg.horizon]);
}
