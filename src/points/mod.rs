//! Point-cloud methods of paper B: the EMD assignment (shared by eval-metrics and the upsampling
//! network's losses), surface detection, training pairs and the temporally coherent patch
//! decomposition.

pub mod blobs;
pub mod confine;
pub mod emd;
pub mod motion;
pub mod patch;
pub mod sample;
pub mod surface;
pub mod upsample;
