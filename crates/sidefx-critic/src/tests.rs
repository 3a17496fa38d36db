use crate::attention::AttentionConfig;
use crate::mask::prefix_suffix;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};

fn input(b: usize, l: usize, d: usize, seed: u64, device: &Device) -> Tensor<3> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let v: Vec<f32> = (0..b * l * d)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    Tensor::from_data(TensorData::new(v, [b, l, d]), device)
}

fn values(t: Tensor<3>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn cfg() -> AttentionConfig {
    AttentionConfig::new(32, 4, 2, 8, 64)
}

#[test]
fn cached_prefix_equals_the_joint_pass() {
    let device = Device::flex();
    let att = cfg().init(&device);
    let (b, p, s) = (2, 7, 5);
    let x = input(b, p + s, 32, 1, &device);
    let (full, _) = att.forward(x.clone(), 0, None, Some(prefix_suffix(b, p, s, &device)));
    assert_eq!(full.dims(), [b, p + s, 32]);
    let (pre, cache) = att.forward(x.clone().narrow(1, 0, p), 0, None, None);
    assert_eq!(cache.len(), p);
    let (suf, _) = att.forward(x.narrow(1, p, s), p, Some(&cache), None);
    let worst = |a: Vec<f32>, b: Vec<f32>| {
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(worst(values(full.clone().narrow(1, 0, p)), values(pre)) < 1e-5);
    assert!(worst(values(full.narrow(1, p, s)), values(suf)) < 1e-5);
}

#[test]
fn the_mask_changes_what_the_prefix_sees() {
    let device = Device::flex();
    let att = cfg().init(&device);
    let (b, p, s) = (1, 4, 4);
    let x = input(b, p + s, 32, 2, &device);
    let (masked, _) = att.forward(x.clone(), 0, None, Some(prefix_suffix(b, p, s, &device)));
    let (open, _) = att.forward(x, 0, None, None);
    let (m, o) = (values(masked.narrow(1, 0, p)), values(open.narrow(1, 0, p)));
    assert!(m.iter().zip(&o).any(|(a, b)| (a - b).abs() > 1e-4));
}

#[test]
fn one_prefix_serves_many_suffixes() {
    let device = Device::flex();
    let att = cfg().init(&device);
    let (p, s, k) = (6, 3, 4);
    let x = input(1, p, 32, 3, &device);
    let suffixes = input(k, s, 32, 4, &device);
    let (_, cache) = att.forward(x.clone(), 0, None, None);
    let (batched, _) = att.forward(suffixes.clone(), p, Some(&cache.repeat_batch(k)), None);
    for i in 0..k {
        let (one, _) = att.forward(suffixes.clone().narrow(0, i, 1), p, Some(&cache), None);
        let a = values(batched.clone().narrow(0, i, 1));
        let b = values(one);
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5));
    }
}

#[test]
fn every_attention_parameter_receives_a_gradient() {
    let device = Device::flex().autodiff();
    let att = cfg().init(&device);
    let x = input(2, 6, 32, 5, &device);
    let (out, _) = att.forward(x, 0, None, Some(prefix_suffix(2, 4, 2, &device)));
    let grads = out.powf_scalar(2.0).sum().backward();
    for (name, w) in [
        ("q", &att.q),
        ("k", &att.kv.k),
        ("v", &att.kv.v),
        ("o", &att.o),
    ] {
        let g = w
            .weight
            .val()
            .grad(&grads)
            .unwrap_or_else(|| panic!("{name} has no gradient"));
        let g = g.into_data().try_to_vec::<f32>().unwrap();
        assert!(g.iter().any(|v| *v != 0.0), "{name}'s gradient is all zero");
    }
}

fn backbone_cfg() -> crate::backbone::BackboneConfig {
    crate::backbone::BackboneConfig::new(crate::block::BlockConfig::new(cfg(), 64), 3)
}

/// The same with a half-width action expert.
fn expert_cfg() -> crate::backbone::BackboneConfig {
    let e = AttentionConfig::new(16, 4, 2, 8, 64);
    backbone_cfg().with_expert(Some(crate::block::BlockConfig::new(e, 32)))
}

fn worst(a: Vec<f32>, b: Vec<f32>) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

#[test]
fn backbone_prefix_cache_equals_the_joint_pass() {
    let device = Device::flex();
    for c in [backbone_cfg(), expert_cfg()] {
        let bb = c.init(&device);
        let (b, p, s) = (2, 9, 6);
        let pre = input(b, p, 32, 6, &device);
        let suf = input(b, s, c.suffix_width(), 8, &device);
        let joint = bb.joint(
            pre.clone(),
            suf.clone(),
            Some(prefix_suffix(b, p, s, &device)),
        );
        let cache = bb.encode_prefix(pre);
        assert_eq!(cache.len(), p);
        assert_eq!(cache.layers.len(), 3);
        let cached = bb.suffix(suf, &cache);
        assert_eq!(cached.dims(), [b, s, c.suffix_width()]);
        assert!(worst(values(joint), values(cached)) < 1e-5);
    }
}

#[test]
fn every_backbone_parameter_receives_a_gradient() {
    let device = Device::flex().autodiff();
    // 3 blocks × (2 norms + 4 attention + 3 MLP) + the final norm; with an
    // expert: 2 prefix blocks, the key/value layer (norm, k, v), 3 expert blocks
    for (c, params) in [
        (backbone_cfg(), 3 * 9 + 1),
        (expert_cfg(), 2 * 9 + 3 + 3 * 9 + 1),
    ] {
        let bb = c.init(&device);
        let (p, s) = (5, 4);
        let cache = bb.encode_prefix(input(2, p, 32, 7, &device));
        // through the cached path: the prefix's parameters get gradients via the cache
        let out = bb.suffix(input(2, s, c.suffix_width(), 9, &device), &cache);
        let grads = out.powf_scalar(2.0).sum().backward();
        let check = crate::grads::coverage(&bb, &grads);
        assert_eq!(check.total, params);
        assert!(check.missing.is_empty(), "no gradient: {:?}", check.missing);
    }
}
