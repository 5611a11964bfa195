//! Model cards: what a weights file is (architecture, input, normalisation,
//! width scale, provenance, licence). Read from `<weights>.card.toml` beside a
//! weights file when present; the published weights in `../shared/weights`
//! carry JSON cards of their own, from which the input size and channel width
//! are taken; otherwise the architecture's preset fills the card.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::spec::{Arch, McfgVariant, Modality, ModelSpec};
use crate::error::{Error, Result};

/// Normalisation of the network input (the reference *training* pipeline).
pub const NORMALISATION: &str =
    "depth: clip(d - mean(d), -1, 1) in metres; rgb: rgb/255 - mean (one scalar over all channels); channels [depth, R, G, B]";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub architecture: Arch,
    #[serde(default)]
    pub variant: McfgVariant,
    pub modality: Modality,
    /// Network input channels (derived from the modality; recorded for readers).
    pub channels: usize,
    #[serde(default = "default_channel_size")]
    pub channel_size: usize,
    pub input_size: usize,
    pub width_scale: f32,
    #[serde(default = "default_normalisation")]
    pub normalisation: String,
    #[serde(default)]
    pub training_data: String,
    #[serde(default)]
    pub licence: String,
    #[serde(default)]
    pub source: String,
    /// How graspd trained these weights (data, split, epochs, steps, batch, lr,
    /// seed, ...), as `graspd train` writes it: kept as a table so cards with
    /// extra keys (the default model's `init`, say) survive a read and show in
    /// `GET /v1/model`. Last, because TOML puts tables after plain keys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<toml::Table>,
}

fn default_channel_size() -> usize {
    16
}
fn default_normalisation() -> String {
    NORMALISATION.to_string()
}

impl ModelCard {
    pub fn from_spec(spec: &ModelSpec) -> ModelCard {
        ModelCard {
            architecture: spec.arch,
            variant: spec.variant,
            modality: spec.modality,
            channels: spec.in_channels(),
            channel_size: spec.channel_size,
            input_size: spec.input_size,
            width_scale: spec.width_scale,
            normalisation: NORMALISATION.to_string(),
            training_data: String::new(),
            licence: String::new(),
            source: String::new(),
            training: None,
        }
    }

    /// Record a change made to trained weights afterwards (`graspd
    /// bn-stats`, `graspd refit-heads`): appended to `source` and kept under
    /// `[training] key`.
    pub fn record_change(&mut self, key: &str, what: String) {
        self.source = if self.source.is_empty() {
            what.clone()
        } else {
            format!("{}; {what}", self.source)
        };
        self.training
            .get_or_insert_with(toml::Table::new)
            .insert(key.into(), toml::Value::String(what));
    }

    /// The spec this card describes, keeping the dropout of the preset.
    pub fn spec(&self) -> ModelSpec {
        let mut spec = ModelSpec::preset(self.architecture);
        spec.variant = self.variant;
        spec.modality = self.modality;
        spec.channel_size = self.channel_size;
        spec.input_size = self.input_size;
        spec.width_scale = self.width_scale;
        spec
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("model card serialises")
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.to_toml()).map_err(|e| Error::io(path, e))
    }

    pub fn load_toml(path: &Path) -> Result<ModelCard> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        ModelCard::from_toml_str(&text, &path.display().to_string())
    }

    /// Parse a card; `origin` names it in errors (a path, or the embedded model).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ModelCard> {
        let card: ModelCard =
            toml::from_str(text).map_err(|e| Error::Config(format!("{origin}: {e}")))?;
        if card.channels != card.modality.channels() {
            return Err(Error::Config(format!(
                "{origin}: channels = {} but modality {} has {}",
                card.channels,
                card.modality,
                card.modality.channels()
            )));
        }
        Ok(card)
    }

    /// The card for a weights file of `arch`: our own `.card.toml` beside it,
    /// else the published JSON card beside it, else the preset.
    pub fn for_weights(arch: Arch, weights: &Path) -> Result<ModelCard> {
        if let Some(p) = existing(card_path(weights)) {
            let card = ModelCard::load_toml(&p)?;
            if card.architecture != arch {
                return Err(Error::WeightsMismatch(format!(
                    "{} is a {} card, but --model is {arch}",
                    p.display(),
                    card.architecture
                )));
            }
            return Ok(card);
        }
        let mut card = ModelCard::from_spec(&ModelSpec::preset(arch));
        if let Some(p) = existing(weights.with_extension("json")) {
            card.merge_published_json(&p)?;
            if card.licence.is_empty() {
                card.licence = known_licence(weights)?.unwrap_or_default().to_string();
            }
        }
        Ok(card)
    }

    /// Take what the published JSON cards state (input size, channel width,
    /// input channels, training data, licence); keep preset values otherwise.
    fn merge_published_json(&mut self, path: &Path) -> Result<()> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
        let ctor = &v["constructor"];
        if let Some(cs) = ctor["channel_size"].as_u64() {
            self.channel_size = cs as usize;
        }
        let in_ch = ctor["input_channels"]
            .as_u64()
            .or_else(|| v["input_channels"].as_u64());
        if let Some(c) = in_ch {
            self.modality = match c {
                1 => Modality::Depth,
                3 => Modality::Rgb,
                4 => Modality::Rgbd,
                other => {
                    return Err(Error::Config(format!(
                        "{}: input_channels {other}",
                        path.display()
                    )))
                }
            };
            self.channels = c as usize;
        }
        let size = v["input_size"][0]
            .as_u64()
            .or_else(|| v["input"]["shape"][2].as_u64());
        if let Some(s) = size {
            self.input_size = s as usize;
        }
        for key in ["training_dataset", "training_data"] {
            if let Some(s) = v[key].as_str() {
                self.training_data = s.to_string();
            }
        }
        for key in ["license", "licence"] {
            if let Some(s) = v[key].as_str() {
                self.licence = s.to_string();
            }
        }
        if let Some(s) = v["model"].as_str().or_else(|| v["architecture"].as_str()) {
            self.source = s.to_string();
        }
        Ok(())
    }
}

/// Licences of published weights whose JSON card states none, keyed by the
/// weights file's sha256. The GR-ConvNet3 card in `../shared/weights` has no
/// licence key; `../shared/README.md` gives the licence of the repository the
/// weights come from, so the card records that, saying where it came from.
const LICENCES_BY_SHA256: &[(&str, &str)] = &[(
    // grconvnet3-cornell-rgbd-ch16.safetensors (skumra/robotic-grasping @183c6f6)
    "901e8c283a08ec661f78456f4f04c0e6510d12d894a59f6aa5dfd3d3a64c93d9",
    "BSD-3-Clause, (c) 2019 Sulabh Kumra, MABL, RIT (from ../shared/README.md; \
     the weights' JSON card states none)",
)];

/// The known licence of these exact weights, if the table has them.
fn known_licence(weights: &Path) -> Result<Option<&'static str>> {
    let bytes = std::fs::read(weights).map_err(|e| Error::io(weights, e))?;
    let sha = super::embedded::hex_sha256(&bytes);
    Ok(licence_by_sha256(&sha))
}

fn licence_by_sha256(sha256: &str) -> Option<&'static str> {
    LICENCES_BY_SHA256
        .iter()
        .find(|(sha, _)| *sha == sha256)
        .map(|(_, licence)| *licence)
}

/// `foo.safetensors` -> `foo.card.toml`.
pub fn card_path(weights: &Path) -> PathBuf {
    weights.with_extension("card.toml")
}

fn existing(p: PathBuf) -> Option<PathBuf> {
    p.is_file().then_some(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn licence_falls_back_to_the_known_one_for_those_weights() {
        let gr = LICENCES_BY_SHA256[0].0;
        assert!(licence_by_sha256(gr).unwrap().starts_with("BSD-3-Clause"));
        assert_eq!(licence_by_sha256(&"0".repeat(64)), None);
    }
}
