//! A robot's request, read through its key map into what the models take:
//! an [`Observation`] (camera images, state, instruction) and candidate
//! chunks. Errors name the robot's field, since that is what its
//! engineer can fix.

use crate::codec::{Dtype, Message, NdArray, WireError};
use crate::keys::{Field, KeyMap};
use sidefx_critic::processor::{Chunk, Observation};
use sidefx_dataset::RgbImage;

/// A camera image: `uint8` in HWC (`[H, W, 3]`, as openpi's LIBERO and
/// DROID clients send) or CHW (`[3, H, W]`, as its ALOHA client sends).
pub fn image(a: &NdArray, field: &str) -> Result<RgbImage, WireError> {
    let bad = |why: &str| {
        WireError::field(
            field,
            format!(
                "{why}: a camera image is a uint8 array [H, W, 3] or [3, H, W], got {} {:?}",
                a.dtype.numpy(),
                a.shape
            ),
        )
    };
    if a.dtype != Dtype::U8 {
        return Err(bad("wrong dtype"));
    }
    let (h, w, pixels) = match a.shape[..] {
        [h, w, 3] => (h, w, a.data.clone()),
        [3, h, w] => {
            let plane = h * w;
            let pixels = (0..plane)
                .flat_map(|i| [a.data[i], a.data[plane + i], a.data[2 * plane + i]])
                .collect();
            (h, w, pixels)
        }
        _ => return Err(bad("wrong shape")),
    };
    if h == 0 || w == 0 {
        return Err(bad("empty image"));
    }
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        pixels,
    })
}

/// A one-dimensional vector of numbers (`[n]`, or `[1, n]`), all finite.
pub fn vector(a: &NdArray, field: &str) -> Result<Vec<f32>, WireError> {
    let flat = match a.shape[..] {
        [_] | [1, _] => a.to_f32(),
        _ => {
            return Err(WireError::field(
                field,
                format!("shape {:?}: a vector [n] was expected", a.shape),
            ));
        }
    };
    finite(&flat, field)?;
    Ok(flat)
}

fn finite(values: &[f32], field: &str) -> Result<(), WireError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(WireError::field(
            field,
            format!("element {i} is {}, not a finite number", values[i]),
        )),
        None => Ok(()),
    }
}

/// Chunks of actions: `[K, H, D]`, or one chunk `[H, D]`.
pub fn chunks(a: &NdArray, field: &str) -> Result<Vec<Chunk>, WireError> {
    let (k, h, d) = match a.shape[..] {
        [k, h, d] => (k, h, d),
        [h, d] => (1, h, d),
        _ => {
            return Err(WireError::field(
                field,
                format!("shape {:?}: chunks are [K, H, D] or one [H, D]", a.shape),
            ));
        }
    };
    if k == 0 || h == 0 || d == 0 {
        return Err(WireError::field(
            field,
            format!("shape {:?} holds no actions", a.shape),
        ));
    }
    let flat = a.to_f32();
    finite(&flat, field)?;
    Ok(flat
        .chunks_exact(h * d)
        .map(|c| c.chunks_exact(d).map(<[f32]>::to_vec).collect())
        .collect())
}

/// The observation a model reads, through the robot's key map.
pub fn observation(msg: &Message, keys: &KeyMap) -> Result<Observation, WireError> {
    let images = keys
        .cameras
        .iter()
        .map(|(camera, field)| {
            let name = field.name();
            Ok((camera.clone(), image(&field.array(msg)?, &name)?))
        })
        .collect::<Result<_, WireError>>()?;
    let state = vector(&keys.state.array(msg)?, &keys.state.name())?;
    let instruction = keys.prompt.text(msg)?;
    let environment = match &keys.environment {
        Some(f) => Some(vector(&f.array(msg)?, &f.name())?),
        None => None,
    };
    Ok(Observation {
        images,
        state,
        instruction,
        environment,
    })
}

/// The candidate chunks a critic request carries.
pub fn candidates(msg: &Message, keys: &KeyMap) -> Result<Vec<Chunk>, WireError> {
    let f: &Field = &keys.candidates;
    chunks(&f.array(msg)?, &f.name())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chw_and_hwc_images_read_as_the_same_picture() {
        // 2×2 image: pixel i = (i, 10 + i, 20 + i)
        let hwc: Vec<u8> = (0..4).flat_map(|i| [i, 10 + i, 20 + i]).collect();
        let chw: Vec<u8> = (0..3)
            .flat_map(|c| (0..4).map(move |i| 10 * c + i))
            .collect();
        let a = image(&NdArray::from_u8(vec![2, 2, 3], hwc.clone()), "cam").unwrap();
        let b = image(&NdArray::from_u8(vec![3, 2, 2], chw), "cam").unwrap();
        assert_eq!(a, b);
        assert_eq!(a.pixels, hwc);
        let e = image(
            &NdArray::from_f32(vec![2, 2, 3], &[0.0; 12]),
            "observation/image",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`observation/image`: wrong dtype") && e.contains("<f4 [2, 2, 3]"),
            "{e}"
        );
        let e = image(&NdArray::from_u8(vec![4, 4], vec![0; 16]), "cam").unwrap_err();
        assert!(e.to_string().contains("wrong shape"), "{e}");
    }

    #[test]
    fn chunks_and_vectors_are_checked_for_shape_and_finiteness() {
        let one = NdArray::from_f64(vec![2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(
            chunks(&one, "actions").unwrap(),
            vec![vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]]
        );
        let two = NdArray::from_f32(vec![2, 1, 2], &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(chunks(&two, "actions").unwrap().len(), 2);
        let nan = NdArray::from_f32(vec![1, 2], &[0.0, f32::NAN]);
        let e = chunks(&nan, "actions").unwrap_err().to_string();
        assert!(e.contains("`actions`: element 1 is NaN"), "{e}");
        let e = chunks(&NdArray::from_f32(vec![4], &[0.0; 4]), "actions").unwrap_err();
        assert!(e.to_string().contains("[K, H, D]"), "{e}");
        assert_eq!(
            vector(&NdArray::from_f32(vec![1, 2], &[1.0, 2.0]), "s").unwrap(),
            [1.0, 2.0]
        );
        let e = vector(
            &NdArray::from_f32(vec![2, 2], &[0.0; 4]),
            "observation/state",
        );
        assert!(
            e.unwrap_err()
                .to_string()
                .contains("`observation/state`: shape [2, 2]")
        );
    }
}
