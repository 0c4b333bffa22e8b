//! Monodepth2's model files, both ways: a branch checkpoint exported as the `encoder.pth` and `depth.pth`
//! that Monodepth2's `trainer.save_model` writes (so its `test_simple.py` and `evaluate_depth.py` load them
//! unchanged), and a job's depth networks initialised from such a pair (`model.init_monodepth2`).
//!
//! Our `DepthNet` is Monodepth2's architecture: the ResNet18 encoder with the `(x − 0.45)/0.225` input
//! normalisation inside it, the depth decoder with channels 16/32/64/128/256 (`decoder_width = 1.0`),
//! reflection-padded 3×3 convolutions, ELU, nearest ×2 upsampling, skips, and sigmoid disparity at four scales.
//! Only a network of exactly that shape (`encoder_width = decoder_width = 1.0`, `scales = 4`) crosses over.
//! The entries and their order are in [`layout`]; what each file holds is in [`export`].

mod error;
pub mod export;
pub mod import;
pub mod layout;

pub use error::Monodepth2Error;
pub use export::{export_checkpoint, EXPORT_FILES};
pub use import::{load_monodepth2, Imported};

use crate::spec::ModelSpec;

/// Checks that the job's networks have Monodepth2's shape; the error names the field that differs.
pub fn check_architecture(model: &ModelSpec) -> Result<(), (&'static str, String)> {
    if model.encoder_width != 1.0 {
        return Err((
            "model.encoder_width",
            format!(
                "{}: Monodepth2's ResnetEncoder(18) is ResNet18 at width 1.0",
                model.encoder_width
            ),
        ));
    }
    if model.decoder_width != 1.0 {
        return Err((
            "model.decoder_width",
            format!(
                "{}: Monodepth2's DepthDecoder has num_ch_dec = [16, 32, 64, 128, 256], width 1.0",
                model.decoder_width
            ),
        ));
    }
    if model.scales != 4 {
        return Err((
            "model.scales",
            format!(
                "{}: Monodepth2's DepthDecoder has scales 0-3 (4)",
                model.scales
            ),
        ));
    }
    Ok(())
}
