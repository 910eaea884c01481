//! Paper B's patches as data: a frame's patch decomposition and the padding value of patch
//! rows, shared by `points::patch` (which computes them) and `io` (which stores them), and kept
//! below both.

/// Value of every coordinate of a padding row (outside the patch range [-1, 1]).
pub const PAD: f32 = -2.0;

/// Kinds of centres.
pub const BAND: i32 = 0;
pub const FILL: i32 = 1;

/// The patches of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Decomposition<const D: usize> {
    pub centers: Vec<[f32; D]>,
    /// Persistent patch ids (the same patch keeps its id while it persists).
    pub patch_ids: Vec<i64>,
    /// The particle id each centre sits on.
    pub anchors: Vec<i64>,
    /// [`BAND`] or [`FILL`].
    pub kinds: Vec<i32>,
    /// Members of patch p: `members[offsets[p]..offsets[p + 1]]` (point indices of the frame).
    pub offsets: Vec<i64>,
    pub members: Vec<i64>,
    /// Per point: the patch whose centre is nearest among those containing it (−1: none).
    pub owner: Vec<i64>,
    /// Per point: distance to the surface.
    pub surface_distance: Vec<f32>,
    /// Centres carried over from the previous frame.
    pub persisted: usize,
    /// Centres the previous frame had.
    pub previous: usize,
}
