//! The tensors of a LeRobot π0/π0.5 `model.safetensors`: every name, its
//! shape as the file lays it out (PyTorch's `[out, in]`) and the dtype the
//! published bf16 files give it. A file's header can then be checked
//! against a configuration without reading its data (`check_header`).

use super::gemma::GemmaConfig;
use super::load::{LoadError, LoadReport, Names, check_dtype, read_header};
use super::model::{PiConfig, PiVariant};
use std::collections::BTreeMap;
use std::path::Path;

/// One tensor of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileTensor {
    pub name: String,
    pub shape: Vec<usize>,
    /// "F32" for the tensors openpi keeps in f32 when it casts to bf16 (the
    /// patch and position embeddings, and every name holding
    /// `input_layernorm`, `post_attention_layernorm` or `model.norm`: the
    /// Gemma norms, adaRMS included, but not SigLIP's LayerNorms) and for
    /// the action and time projections, which it does not cast; else "BF16".
    pub dtype: &'static str,
}

/// Every tensor of a π0/π0.5 file of this configuration, in file order.
pub fn pi_tensors(cfg: &PiConfig) -> Vec<FileTensor> {
    let mut out = Vec::new();
    let mut add = |name: String, shape: Vec<usize>, f32: bool| {
        out.push(FileTensor {
            name,
            shape,
            dtype: if f32 { "F32" } else { "BF16" },
        })
    };
    let v = &cfg.paligemma.vision;
    let vis = "paligemma_with_expert.paligemma.model.vision_tower.vision_model.";
    let (w, m) = (v.width, v.mlp);
    add(
        format!("{vis}embeddings.patch_embedding.weight"),
        vec![w, 3, v.patch, v.patch],
        true,
    );
    add(
        format!("{vis}embeddings.patch_embedding.bias"),
        vec![w],
        true,
    );
    add(
        format!("{vis}embeddings.position_embedding.weight"),
        vec![v.tokens(), w],
        true,
    );
    for i in 0..v.layers {
        let l = format!("{vis}encoder.layers.{i}.");
        for p in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            add(format!("{l}self_attn.{p}.weight"), vec![w, w], false);
            add(format!("{l}self_attn.{p}.bias"), vec![w], false);
        }
        for n in ["layer_norm1", "layer_norm2"] {
            add(format!("{l}{n}.weight"), vec![w], false);
            add(format!("{l}{n}.bias"), vec![w], false);
        }
        add(format!("{l}mlp.fc1.weight"), vec![m, w], false);
        add(format!("{l}mlp.fc1.bias"), vec![m], false);
        add(format!("{l}mlp.fc2.weight"), vec![w, m], false);
        add(format!("{l}mlp.fc2.bias"), vec![w], false);
    }
    add(format!("{vis}post_layernorm.weight"), vec![w], false);
    add(format!("{vis}post_layernorm.bias"), vec![w], false);
    let lang = &cfg.paligemma.language;
    let pg = "paligemma_with_expert.paligemma.";
    add(
        format!("{pg}model.multi_modal_projector.linear.weight"),
        vec![lang.width, w],
        false,
    );
    add(
        format!("{pg}model.multi_modal_projector.linear.bias"),
        vec![lang.width],
        false,
    );
    add(
        format!("{pg}lm_head.weight"),
        vec![lang.vocab, lang.width],
        false,
    );
    gemma(&mut add, &format!("{pg}model.language_model."), lang);
    let ex = "paligemma_with_expert.gemma_expert.";
    gemma(&mut add, &format!("{ex}model."), &cfg.expert);
    // Stored by the published files, read by nothing.
    add(
        format!("{ex}lm_head.weight"),
        vec![lang.vocab, cfg.expert.width],
        false,
    );
    let (ew, a) = (cfg.expert.width, cfg.action_dim);
    let mut lin = |name: &str, o: usize, i: usize| {
        add(format!("{name}.weight"), vec![o, i], true);
        add(format!("{name}.bias"), vec![o], true);
    };
    lin("action_in_proj", ew, a);
    lin("action_out_proj", a, ew);
    match cfg.variant {
        PiVariant::Pi05 => {
            lin("time_mlp_in", ew, ew);
            lin("time_mlp_out", ew, ew);
        }
        PiVariant::Pi0 => {
            lin("state_proj", ew, a);
            lin("action_time_mlp_in", ew, 2 * ew);
            lin("action_time_mlp_out", ew, ew);
        }
    }
    out
}

fn gemma(add: &mut impl FnMut(String, Vec<usize>, bool), prefix: &str, g: &GemmaConfig) {
    let (w, q, kv) = (g.width, g.heads * g.head_dim, g.kv_heads * g.head_dim);
    let mut norm = |name: String| {
        if g.adaptive {
            add(format!("{name}.dense.weight"), vec![3 * w, w], true);
            add(format!("{name}.dense.bias"), vec![3 * w], true);
        } else {
            add(format!("{name}.weight"), vec![w], true);
        }
    };
    for i in 0..g.layers {
        let l = format!("{prefix}layers.{i}.");
        norm(format!("{l}input_layernorm"));
        norm(format!("{l}post_attention_layernorm"));
    }
    norm(format!("{prefix}norm"));
    for i in 0..g.layers {
        let l = format!("{prefix}layers.{i}.");
        add(format!("{l}self_attn.q_proj.weight"), vec![q, w], false);
        add(format!("{l}self_attn.k_proj.weight"), vec![kv, w], false);
        add(format!("{l}self_attn.v_proj.weight"), vec![kv, w], false);
        add(format!("{l}self_attn.o_proj.weight"), vec![w, q], false);
        add(format!("{l}mlp.gate_proj.weight"), vec![g.mlp, w], false);
        add(format!("{l}mlp.up_proj.weight"), vec![g.mlp, w], false);
        add(format!("{l}mlp.down_proj.weight"), vec![w, g.mlp], false);
    }
}

/// Checks a file's header against a configuration without reading any
/// data: every tensor the model reads must have its shape and a float
/// dtype; what the model needs and the file lacks is reported as to be
/// initialised, what the file has and the model does not read as unused.
pub fn check_header(path: &Path, cfg: &PiConfig, names: &Names) -> Result<LoadReport, LoadError> {
    let header = read_header(path)?;
    let expected: BTreeMap<String, Vec<usize>> = pi_tensors(cfg)
        .into_iter()
        .filter_map(|t| Some((names.module_path(&t.name, false)?, t.shape)))
        .collect();
    let has_embedding = names.has_embedding(header.keys());
    let mut report = LoadReport::default();
    let mut seen = std::collections::BTreeSet::new();
    for (name, entry) in &header {
        match names.module_path(name, has_embedding) {
            Some(p) if expected.contains_key(&p) => {
                check_dtype(path, name, entry)?;
                if entry.shape != expected[&p] {
                    return Err(LoadError::Shape {
                        path: path.to_path_buf(),
                        tensor: name.clone(),
                        expected: expected[&p].clone(),
                        found: entry.shape.clone(),
                    });
                }
                report.loaded.push(name.clone());
                seen.insert(p);
            }
            _ => report.ignored.push(name.clone()),
        }
    }
    report.initialised = expected.into_keys().filter(|p| !seen.contains(p)).collect();
    Ok(report)
}
