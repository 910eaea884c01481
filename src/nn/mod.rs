//! Neural-network pieces on top of candle that the two methods share: the N-dimensional
//! transposed convolution (a custom op with rayon forward and backward), small dense networks,
//! Adam, and model files (`model.safetensors` + `model.json`).

pub mod convt;
