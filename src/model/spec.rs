//! What a network is: architecture, variant, input modality and the numbers
//! the pipeline needs around it (input size, width scale). Named presets make
//! `--model grconvnet3 --weights FILE` enough for the published weights.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::Error;

/// Deserialises a name through its `FromStr`, so a config file, an
/// environment variable, a model card and the command line all accept the
/// same spellings (case, aliases) with the same error message. A number is
/// read as its decimal text (`variant = 2` is `"2"`, i.e. variant ii).
pub(crate) fn deserialize_from_str<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: FromStr,
    T::Err: fmt::Display,
{
    struct Text;
    impl serde::de::Visitor<'_> for Text {
        type Value = String;
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a name")
        }
        fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<String, E> {
            Ok(v.to_string())
        }
        fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<String, E> {
            Ok(v.to_string())
        }
        fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<String, E> {
            Ok(v.to_string())
        }
    }
    d.deserialize_any(Text)?
        .parse()
        .map_err(serde::de::Error::custom)
}

/// `Deserialize` through `FromStr` (see [`deserialize_from_str`]).
macro_rules! deserialize_via_from_str {
    ($($t:ty),*) => {$(
        impl<'de> Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                $crate::model::spec::deserialize_from_str(d)
            }
        }
    )*};
}
pub(crate) use deserialize_via_from_str;

deserialize_via_from_str!(Arch, McfgVariant, Modality);

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Arch {
    /// MCFG-Net (Huang et al., Technologies 2025).
    McfgNet,
    /// GR-ConvNet3, `GenerativeResnet` of skumra/robotic-grasping.
    #[serde(rename = "grconvnet3")]
    GrConvNet3,
    /// GG-CNN, dougsm/ggcnn `models/ggcnn.py`.
    Ggcnn,
    /// GG-CNN2, dougsm/ggcnn `models/ggcnn2.py`.
    #[serde(rename = "ggcnn2")]
    Ggcnn2,
}

impl Arch {
    pub const ALL: [Arch; 4] = [Arch::McfgNet, Arch::GrConvNet3, Arch::Ggcnn, Arch::Ggcnn2];

    pub fn name(self) -> &'static str {
        match self {
            Arch::McfgNet => "mcfg-net",
            Arch::GrConvNet3 => "grconvnet3",
            Arch::Ggcnn => "ggcnn",
            Arch::Ggcnn2 => "ggcnn2",
        }
    }
}

impl fmt::Display for Arch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Arch {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().replace('_', "-").as_str() {
            "mcfg-net" | "mcfgnet" | "mcfg" => Ok(Arch::McfgNet),
            "grconvnet3" | "grconvnet" | "gr-convnet3" | "gr-convnet" => Ok(Arch::GrConvNet3),
            "ggcnn" | "gg-cnn" => Ok(Arch::Ggcnn),
            "ggcnn2" | "gg-cnn2" => Ok(Arch::Ggcnn2),
            other => Err(Error::UnknownModel(format!(
                "'{other}' (known: mcfg-net, grconvnet3, ggcnn, ggcnn2)"
            ))),
        }
    }
}

/// MCFG-Net ablation variants (paper, Table "ablation"): which modules are on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum McfgVariant {
    /// MSFEM and CFAM.
    #[default]
    Full,
    /// Neither module.
    I,
    /// MSFEM only.
    II,
    /// CFAM only.
    III,
}

impl McfgVariant {
    pub const ALL: [McfgVariant; 4] = [
        McfgVariant::Full,
        McfgVariant::I,
        McfgVariant::II,
        McfgVariant::III,
    ];

    pub fn has_msfem(self) -> bool {
        matches!(self, McfgVariant::Full | McfgVariant::II)
    }
    pub fn has_cfam(self) -> bool {
        matches!(self, McfgVariant::Full | McfgVariant::III)
    }
    pub fn name(self) -> &'static str {
        match self {
            McfgVariant::Full => "full",
            McfgVariant::I => "i",
            McfgVariant::II => "ii",
            McfgVariant::III => "iii",
        }
    }
}

impl fmt::Display for McfgVariant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for McfgVariant {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().as_str() {
            "full" => Ok(McfgVariant::Full),
            "i" | "1" => Ok(McfgVariant::I),
            "ii" | "2" => Ok(McfgVariant::II),
            "iii" | "3" => Ok(McfgVariant::III),
            other => Err(Error::UnknownModel(format!(
                "variant '{other}' (known: full, i, ii, iii)"
            ))),
        }
    }
}

/// Which images the network sees. Channel order is always [depth, R, G, B].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    #[default]
    Rgbd,
    Depth,
    Rgb,
}

impl Modality {
    pub fn channels(self) -> usize {
        match self {
            Modality::Rgbd => 4,
            Modality::Depth => 1,
            Modality::Rgb => 3,
        }
    }
    pub fn uses_depth(self) -> bool {
        matches!(self, Modality::Rgbd | Modality::Depth)
    }
    pub fn uses_rgb(self) -> bool {
        matches!(self, Modality::Rgbd | Modality::Rgb)
    }
    pub fn name(self) -> &'static str {
        match self {
            Modality::Rgbd => "rgbd",
            Modality::Depth => "depth",
            Modality::Rgb => "rgb",
        }
    }
}

impl fmt::Display for Modality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Modality {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().replace('-', "").as_str() {
            "rgbd" => Ok(Modality::Rgbd),
            "depth" | "d" => Ok(Modality::Depth),
            "rgb" => Ok(Modality::Rgb),
            other => Err(Error::UnknownModel(format!(
                "modality '{other}' (known: rgbd, depth, rgb)"
            ))),
        }
    }
}

/// Everything needed to build a network and to feed and read it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelSpec {
    pub arch: Arch,
    /// Only meaningful for MCFG-Net.
    #[serde(default)]
    pub variant: McfgVariant,
    pub modality: Modality,
    /// GR-ConvNet3 `channel_size` (16 for the published weights, 32 in the paper).
    #[serde(default = "default_channel_size")]
    pub channel_size: usize,
    /// Square network input side in pixels.
    pub input_size: usize,
    /// The width head predicts opening / width_scale.
    pub width_scale: f32,
    /// Dropout probability before the heads (GR-ConvNet3: 0.1, training only).
    #[serde(default)]
    pub dropout: f32,
}

fn default_channel_size() -> usize {
    16
}

impl ModelSpec {
    /// The preset for an architecture: what its published weights expect.
    pub fn preset(arch: Arch) -> ModelSpec {
        match arch {
            Arch::McfgNet => ModelSpec {
                arch,
                variant: McfgVariant::Full,
                modality: Modality::Rgbd,
                channel_size: 64,
                input_size: 224,
                width_scale: 150.0,
                dropout: 0.1,
            },
            Arch::GrConvNet3 => ModelSpec {
                arch,
                variant: McfgVariant::Full,
                modality: Modality::Rgbd,
                channel_size: 16,
                input_size: 224,
                width_scale: 150.0,
                dropout: 0.1,
            },
            Arch::Ggcnn | Arch::Ggcnn2 => ModelSpec {
                arch,
                variant: McfgVariant::Full,
                modality: Modality::Depth,
                channel_size: 16,
                input_size: 300,
                width_scale: 150.0,
                dropout: 0.0,
            },
        }
    }

    /// A short human id, e.g. `mcfg-net/full/rgbd` or `grconvnet3-ch16/rgbd`.
    pub fn id(&self) -> String {
        match self.arch {
            Arch::McfgNet => format!("{}/{}/{}", self.arch, self.variant, self.modality),
            Arch::GrConvNet3 => format!("{}-ch{}/{}", self.arch, self.channel_size, self.modality),
            _ => format!("{}/{}", self.arch, self.modality),
        }
    }

    pub fn in_channels(&self) -> usize {
        self.modality.channels()
    }

    /// The input side must be a multiple of this for the decoder to return to it.
    pub fn input_multiple(&self) -> usize {
        match self.arch {
            // Two stride-2 stages must invert exactly for the skip
            // concatenations; MSFEM's pools use adaptive windows at any size.
            Arch::McfgNet | Arch::GrConvNet3 | Arch::Ggcnn2 => 4,
            // Strides 3 * 2 * 2.
            Arch::Ggcnn => 12,
        }
    }

    pub fn validate(&self) -> Result<(), Error> {
        if self.input_size < 32 || self.input_size > 2048 {
            return Err(Error::Config(format!(
                "input_size {} out of range 32..=2048",
                self.input_size
            )));
        }
        if !(self.width_scale.is_finite() && self.width_scale > 0.0) {
            return Err(Error::Config(format!(
                "width_scale must be > 0, got {}",
                self.width_scale
            )));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(Error::Config(format!(
                "dropout must be in [0, 1), got {}",
                self.dropout
            )));
        }
        let multiple = self.input_multiple();
        if !self.input_size.is_multiple_of(multiple) {
            return Err(Error::Config(format!(
                "{} needs an input size divisible by {multiple} (its down- and up-sampling must land back on the input size), got {}",
                self.arch, self.input_size
            )));
        }
        if self.channel_size == 0 {
            return Err(Error::Config("channel_size must be > 0".into()));
        }
        Ok(())
    }
}
