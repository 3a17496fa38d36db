//! Checks of what the critic is given, with errors that name the field.

use crate::model::{CriticConfig, ModelInput};

/// A critic input that does not fit the model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("{field}: shape {got:?}, the model takes {want:?}")]
    Shape {
        field: &'static str,
        got: Vec<usize>,
        want: Vec<usize>,
    },
    #[error("{field}: value {value} at flat index {index} is not finite")]
    NotFinite {
        field: &'static str,
        index: usize,
        value: f32,
    },
    #[error("{field}: batch of {got}, the other inputs have {want}")]
    Batch {
        field: &'static str,
        got: usize,
        want: usize,
    },
}

fn shape(field: &'static str, got: &[usize], want: &[usize]) -> Result<(), InputError> {
    if got == want {
        Ok(())
    } else {
        Err(InputError::Shape {
            field,
            got: got.to_vec(),
            want: want.to_vec(),
        })
    }
}

fn finite(field: &'static str, t: &burn::tensor::Tensor<2>) -> Result<(), InputError> {
    let v = t.to_data().try_to_vec::<f32>().unwrap_or_default();
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(InputError::NotFinite {
            field,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

impl CriticConfig {
    /// Checks shapes (cameras, image size, text length, state and action
    /// sizes, chunk length) and that state and actions are finite.
    pub fn check(&self, x: &ModelInput) -> Result<(), InputError> {
        let b = x.images.dims()[0];
        let s = self.image_size;
        shape("images", &x.images.dims(), &[b, self.cameras, 3, s, s])?;
        let batch = |field, got: usize| {
            if got == b {
                Ok(())
            } else {
                Err(InputError::Batch {
                    field,
                    got,
                    want: b,
                })
            }
        };
        batch("text", x.text.dims()[0])?;
        batch("state", x.state.dims()[0])?;
        batch("actions", x.actions.dims()[0])?;
        shape("text", &x.text.dims(), &[b, self.text_len])?;
        shape("state", &x.state.dims(), &[b, self.state_dim])?;
        shape(
            "actions",
            &x.actions.dims(),
            &[b, self.horizon, self.action_dim],
        )?;
        finite("state", &x.state)?;
        finite(
            "actions",
            &x.actions
                .clone()
                .reshape([b, self.horizon * self.action_dim]),
        )?;
        Ok(())
    }
}
