//! The RTN model a run uses: a file given with `--model`, or the one shipped inside the
//! binary (models/rtn.safetensors; its card is models/README.md).

use anyhow::Context;

use crate::rtn::RtnModel;

/// The shipped RTN model (models/rtn.safetensors; see models/README.md).
pub const SHIPPED_MODEL: &[u8] = include_bytes!("../../models/rtn.safetensors");

/// The RTN model at `path`, or the shipped one.
pub fn load_model(path: Option<&std::path::Path>) -> anyhow::Result<RtnModel> {
    match path {
        Some(p) => {
            RtnModel::load(p).with_context(|| format!("loading the RTN model {}", p.display()))
        }
        None => {
            let tensors =
                candle_core::safetensors::load_buffer(SHIPPED_MODEL, &candle_core::Device::Cpu)
                    .context("reading the shipped RTN model")?;
            RtnModel::from_named(tensors).context("the shipped RTN model")
        }
    }
}
