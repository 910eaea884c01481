//! Point-cloud methods of paper B. This version has the EMD assignment (shared by eval-metrics
//! and, later, the upsampling network's losses).

pub mod emd;
