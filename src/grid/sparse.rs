//! Block-sparse grids: values stored only in blocks of [`BLOCK`]^D nodes, a background value
//! of each unstored block's sign elsewhere (narrow-band SDFs; docs/FORMATS.md "Sparse grid").

use super::{Grid, GridError};
use rayon::prelude::*;

/// Nodes per block edge.
pub const BLOCK: usize = 4;
const NONE: u32 = u32::MAX;

/// BLOCK^d: the values per block.
pub const fn block_len(d: usize) -> usize {
    BLOCK.pow(d as u32)
}

/// A narrow-band SDF in blocks: node (i, j, …) at `origin + (i, j, …)·spacing` for i < dims;
/// block b holds the nodes b·BLOCK … b·BLOCK + BLOCK − 1 along each axis (x fastest within a
/// block; those beyond `dims` are padding). Unstored nodes are −background inside, +background
/// outside, by their block's sign.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseGrid<const D: usize> {
    origin: [f64; D],
    spacing: f64,
    dims: [usize; D],
    bdims: [usize; D],
    /// Per block (x fastest): its slot among the stored blocks, or NONE.
    slot: Vec<u32>,
    /// Per block: the sign of its unstored nodes (true: inside).
    inside: Vec<bool>,
    /// Stored blocks' coordinates, in slot order (increasing block index).
    coords: Vec<[usize; D]>,
    /// BLOCK^D values per stored block.
    values: Vec<f32>,
    background: f32,
}

impl<const D: usize> SparseGrid<D> {
    /// Checks and assembles a sparse grid from its parts (as read from a file).
    pub fn from_parts(
        origin: [f64; D],
        spacing: f64,
        dims: [usize; D],
        coords: Vec<[usize; D]>,
        values: Vec<f32>,
        inside: Vec<bool>,
        background: f32,
    ) -> Result<Self, String> {
        if !(spacing > 0.0 && spacing.is_finite()) || dims.contains(&0) {
            return Err(format!(
                "invalid placement: spacing {spacing}, dims {dims:?}"
            ));
        }
        if !(background > 0.0 && background.is_finite()) {
            return Err(format!("background must be positive, got {background}"));
        }
        let bdims: [usize; D] = std::array::from_fn(|a| dims[a].div_ceil(BLOCK));
        let nb: usize = bdims.iter().product();
        if inside.len() != nb {
            return Err(format!(
                "block signs: {} entries for {nb} blocks",
                inside.len()
            ));
        }
        if values.len() != coords.len() * block_len(D) {
            return Err(format!(
                "{} values for {} blocks of {}",
                values.len(),
                coords.len(),
                block_len(D)
            ));
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err("non-finite value in a block".into());
        }
        let mut slot = vec![NONE; nb];
        let mut last = None;
        for (k, c) in coords.iter().enumerate() {
            if (0..D).any(|a| c[a] >= bdims[a]) {
                return Err(format!("block {c:?} outside the {bdims:?} blocks"));
            }
            let b = linear(*c, bdims);
            if last.is_some_and(|l| l >= b) {
                return Err("block coordinates not in increasing order".into());
            }
            last = Some(b);
            slot[b] = k as u32;
        }
        Ok(SparseGrid {
            origin,
            spacing,
            dims,
            bdims,
            slot,
            inside,
            coords,
            values,
            background,
        })
    }

    pub fn dims(&self) -> [usize; D] {
        self.dims
    }
    pub fn origin(&self) -> [f64; D] {
        self.origin
    }
    pub fn cell(&self) -> f64 {
        self.spacing
    }
    pub fn block_dims(&self) -> [usize; D] {
        self.bdims
    }
    pub fn coords(&self) -> &[[usize; D]] {
        &self.coords
    }
    pub fn values(&self) -> &[f32] {
        &self.values
    }
    pub fn values_mut(&mut self) -> &mut [f32] {
        &mut self.values
    }
    pub fn block_inside(&self) -> &[bool] {
        &self.inside
    }
    pub fn background(&self) -> f32 {
        self.background
    }
    pub fn num_blocks(&self) -> usize {
        self.coords.len()
    }

    /// The dense grid: stored values, ±background elsewhere.
    pub fn to_dense(&self) -> Result<Grid<D>, GridError> {
        let mut g = Grid::zeros(self.dims, self.origin, [self.spacing; D], 1)?;
        let meta = g.zeros_like(1);
        g.data_mut()
            .par_iter_mut()
            .enumerate()
            .for_each(|(lin, v)| *v = self.value(meta.unlinear(lin)));
        Ok(g)
    }
}

pub fn linear<const D: usize>(c: [usize; D], dims: [usize; D]) -> usize {
    let mut l = 0;
    for a in (0..D).rev() {
        l = l * dims[a] + c[a];
    }
    l
}

pub fn unlinear<const D: usize>(mut l: usize, dims: [usize; D]) -> [usize; D] {
    std::array::from_fn(|a| {
        let v = l % dims[a];
        l /= dims[a];
        v
    })
}

impl<const D: usize> SparseGrid<D> {
    #[inline]
    /// The value at a node inside `dims`.
    pub fn value(&self, idx: [usize; D]) -> f32 {
        let b = linear(idx.map(|i| i / BLOCK), self.bdims);
        match self.slot[b] {
            NONE => {
                if self.inside[b] {
                    -self.background
                } else {
                    self.background
                }
            }
            s => {
                self.values[s as usize * block_len(D) + linear(idx.map(|i| i % BLOCK), [BLOCK; D])]
            }
        }
    }
    /// Stored values (slots): BLOCK^D per stored block.
    pub fn num_slots(&self) -> usize {
        self.values.len()
    }
    /// The node a slot holds (None: padding beyond the grid).
    pub fn node_of_slot(&self, slot: usize) -> Option<[usize; D]> {
        let (s, l) = (slot / block_len(D), slot % block_len(D));
        let c = self.coords[s];
        let local = unlinear(l, [BLOCK; D]);
        let idx: [usize; D] = std::array::from_fn(|a| c[a] * BLOCK + local[a]);
        (0..D).all(|a| idx[a] < self.dims[a]).then_some(idx)
    }
    /// The slot holding a node (None: not stored).
    pub fn slot_of(&self, idx: [usize; D]) -> Option<usize> {
        let b = linear(idx.map(|i| i / BLOCK), self.bdims);
        match self.slot[b] {
            NONE => None,
            s => Some(s as usize * block_len(D) + linear(idx.map(|i| i % BLOCK), [BLOCK; D])),
        }
    }
}
