//! `[model]`: the shape of both networks (encoder and decoder widths, depth range, output scales) and their
//! ImageNet initialisation, and `[encoder]`, the other spelling of that initialisation that parsing folds in.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

use super::paths::check_path;
use super::SpecError;

/// Network shape.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSpec {
    /// Channel multiplier of the ResNet18 encoder (1.0 = torchvision's; smaller for CPU runs).
    pub encoder_width: f64,
    /// Channel multiplier of the decoders (1.0 = Monodepth2's 16/32/64/128/256).
    pub decoder_width: f64,
    /// Depth range of disp_to_depth, metres.
    pub min_depth: f64,
    pub max_depth: f64,
    /// Number of output scales (Monodepth2: 4).
    pub scales: usize,
    /// Optional torchvision ResNet18 ImageNet weights (`.safetensors` or `.pth`).
    pub pretrained: Option<PathBuf>,
    /// Optional Monodepth2 model folder (`encoder.pth` + `depth.pth`, as its `trainer.save_model` writes them)
    /// that initialises both branches' depth networks (the log σ decoder stays fresh).
    pub init_monodepth2: Option<PathBuf>,
}

impl Default for ModelSpec {
    fn default() -> Self {
        ModelSpec {
            encoder_width: 1.0,
            decoder_width: 1.0,
            // Monodepth2's range.
            min_depth: 0.1,
            max_depth: 100.0,
            scales: 4,
            pretrained: None,
            init_monodepth2: None,
        }
    }
}

impl ModelSpec {
    /// Widths in (0, 4], a finite depth range, 1 to 4 scales and a readable weights file.
    pub fn validate(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        for (field, v) in [
            ("model.encoder_width", self.encoder_width),
            ("model.decoder_width", self.decoder_width),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 4.0) {
                return Err(SpecError::new(field, format!("{v}: must be in (0, 4]")));
            }
        }
        if !(self.min_depth > 0.0 && self.min_depth < self.max_depth && self.max_depth.is_finite())
        {
            return Err(SpecError::new(
                "model.min_depth",
                "must satisfy 0 < min_depth < max_depth < inf",
            ));
        }
        if self.scales == 0 || self.scales > 4 {
            return Err(SpecError::new("model.scales", "must be between 1 and 4"));
        }
        self.check_paths(data_roots)
    }

    /// The weights file, confined to `data_roots` by its real path (none = no confinement) and present: what
    /// the coordinator checks at submission and each worker against its own roots before reading it.
    pub fn check_paths(&self, data_roots: &[PathBuf]) -> Result<(), SpecError> {
        if let Some(p) = &self.pretrained {
            check_path("model.pretrained", p, data_roots, false)?;
        }
        if let Some(dir) = &self.init_monodepth2 {
            const FIELD: &str = "model.init_monodepth2";
            if self.pretrained.is_some() {
                return Err(SpecError::new(
                    FIELD,
                    "a Monodepth2 model already holds the encoder's weights; drop model.pretrained",
                ));
            }
            crate::monodepth2::check_architecture(self)
                .map_err(|(field, why)| SpecError::new(FIELD, format!("needs {field} = {why}")))?;
            check_path(FIELD, dir, data_roots, true)?;
            for file in ["encoder.pth", "depth.pth"] {
                check_path(FIELD, &dir.join(file), data_roots, false)?;
            }
        }
        Ok(())
    }
}

/// `[encoder]`: the ImageNet initialisation of both encoders, under the name users of the paper's code know.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderSpec {
    /// Same as `model.pretrained`.
    pub pretrained: Option<PathBuf>,
}

impl EncoderSpec {
    pub(super) fn is_unset(&self) -> bool {
        self.pretrained.is_none()
    }

    /// Move `encoder.pretrained` into `model.pretrained`, leaving this section empty; the same file under both
    /// names is fine, two different files are refused.
    pub(super) fn fold_into(&mut self, model: &mut ModelSpec) -> Result<(), SpecError> {
        let Some(path) = self.pretrained.take() else {
            return Ok(());
        };
        match &model.pretrained {
            Some(other) if *other != path => Err(SpecError::new(
                "encoder.pretrained",
                format!(
                    "{} and model.pretrained = {} are the same setting with two different files; keep one",
                    path.display(),
                    other.display()
                ),
            )),
            _ => {
                model.pretrained = Some(path);
                Ok(())
            }
        }
    }
}
