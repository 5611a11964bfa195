//! The default model compiled into the binary, so `graspd serve`, `detect` and
//! `eval` work on a fresh machine with no weights file: MCFG-Net (full, RGB-D)
//! trained by this project's own `graspd train` (see `models/default/README.md`
//! for the data, epochs and measured accuracy). Embedding the bytes, rather than
//! loading a path relative to the executable, keeps `cargo install`ed and
//! container-copied binaries self-contained.

use sha2::Digest;

use super::{Arch, McfgVariant, Modality, ModelCard};
use crate::error::{Error, Result};

/// Name reported by `GetModel` / `/v1/model` for the embedded weights.
pub const NAME: &str = "embedded:mcfg-net-full-rgbd";

static WEIGHTS: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/default/mcfg-net-full-rgbd.safetensors"
));
static CARD: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/default/mcfg-net-full-rgbd.card.toml"
));

/// The embedded safetensors bytes (PyTorch state_dict key names).
pub fn weights() -> &'static [u8] {
    WEIGHTS
}

/// The embedded model card.
pub fn card() -> Result<ModelCard> {
    ModelCard::from_toml_str(CARD, NAME)
}

/// Whether a model selection without a weights file means the embedded model:
/// MCFG-Net, variant full (or unset), modality RGB-D (or unset). Anything else
/// needs its own weights; guessing a different network's weights would be wrong.
pub fn serves(arch: Arch, variant: Option<McfgVariant>, modality: Option<Modality>) -> bool {
    arch == Arch::McfgNet
        && variant.is_none_or(|v| v == McfgVariant::Full)
        && modality.is_none_or(|m| m == Modality::Rgbd)
}

/// Lower-case hex SHA-256 of the embedded weights.
pub fn sha256() -> String {
    hex_sha256(WEIGHTS)
}

pub(crate) fn hex_sha256(bytes: &[u8]) -> String {
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The error for a selection the embedded model does not cover.
pub fn needs_weights(what: &str) -> Error {
    Error::invalid(format!(
        "--weights is required for {what}: the embedded default model is MCFG-Net (full, RGB-D)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_card_carries_its_training_provenance() {
        let card = card().unwrap();
        let t = card
            .training
            .as_ref()
            .expect("the default model's card has a [training] table");
        for key in ["data", "split", "epochs", "steps", "batch_size", "seed"] {
            assert!(t.contains_key(key), "missing {key} in {t:?}");
        }
        // The card survives a write and a read unchanged.
        let again = ModelCard::from_toml_str(&card.to_toml(), NAME).unwrap();
        assert_eq!(again, card);
    }
}
