//! OpenVDB level sets: our own writer of the `.vdb` file format (version 224, what OpenVDB 6–12
//! write), for one float grid of class "level set" (docs/FORMATS.md, "OpenVDB level sets").
//!
//! The tree is OpenVDB's standard 5-4-3 configuration: a root table of 4096³-voxel internal nodes,
//! each a 32³ table of 128³-voxel internal nodes, each a 16³ table of 8³-voxel leaves. A voxel
//! (i, j, k) is node (i, j, k) of our grid: the transform maps it to origin + spacing·(i, j, k)
//! (`UniformScaleTranslateMap`, or `ScaleTranslateMap` when the spacing differs per axis). As in
//! OpenVDB's own level sets, voxels with |φ| below the half width (3 voxels) are active and hold
//! φ in world units; every other voxel is inactive and holds +background outside the liquid,
//! −background inside (background = the half width in world units); 8³ blocks that hold no
//! active voxel and one sign are tiles, not leaves. Voxels beyond the grid are outside. Values
//! are stored with OpenVDB's active-mask compression (only active values, plus a bit mask where
//! a node's inactive values have both signs), the compression OpenVDB itself uses for level sets.
//! The file's UUID is derived from its content, so equal grids give equal files.

use super::{write_atomic, IoError, Result};
use std::io::Write;
use std::path::Path;

/// `" BDV"` and four zero bytes, read as a little-endian i64.
const MAGIC: i64 = 0x5644_4220;
/// OPENVDB_FILE_VERSION_MULTIPASS_IO: the format OpenVDB 6 to 12 write.
pub const FILE_VERSION: u32 = 224;
/// The library version the header names (the oldest that writes format 224 this way).
const LIBRARY_VERSION: (u32, u32) = (6, 0);
/// io::COMPRESS_ACTIVE_MASK.
const COMPRESS_ACTIVE_MASK: u32 = 2;
/// Half width of the active band, in voxels (OpenVDB's LEVEL_SET_HALF_WIDTH).
pub const HALF_WIDTH: f64 = 3.0;
/// The grid type of a float 5-4-3 tree.
pub const GRID_TYPE: &str = "Tree_float_5_4_3";

/// Per-buffer flags of active-mask compression (io::Compression.h).
const NO_MASK_OR_INACTIVE_VALS: u8 = 0;
const NO_MASK_AND_MINUS_BG: u8 = 1;
const MASK_AND_NO_INACTIVE_VALS: u8 = 3;

/// One level set to write: a dense grid of signed distances, x fastest.
#[derive(Debug, Clone, Copy)]
pub struct LevelSet<'a> {
    /// The grid's name in the file ("surface").
    pub name: &'a str,
    pub dims: [usize; 3],
    pub origin: [f64; 3],
    pub spacing: [f64; 3],
    pub values: &'a [f32],
    /// The "creator" metadata ("liquid-dl sdf-from-particles").
    pub creator: &'a str,
}

impl LevelSet<'_> {
    /// The background value: the half width in world units (of the smallest spacing).
    pub fn background(&self) -> f32 {
        let h = self.spacing.iter().copied().fold(f64::INFINITY, f64::min);
        (HALF_WIDTH * h) as f32
    }
}

/// A leaf: 8³ voxels, z fastest (OpenVDB's order).
struct Leaf {
    active: [u64; 8],
    values: Box<[f32; 512]>,
}

/// An internal node over `N` slots (16³ for the lower level, 32³ for the upper); slots without a
/// child are inactive tiles of value `tiles[slot]`.
struct Internal<C> {
    children: Vec<(usize, C)>,
    tiles: Vec<f32>,
}

/// What one block of the tree turned out to be.
enum Block<C> {
    /// No active voxel, every value +background (the default: nothing is stored).
    Outside,
    /// No active voxel, every value −background.
    Inside,
    Node(C),
}

type Lower = Internal<Leaf>;
type Upper = Internal<Lower>;

/// Builds the tree of `ls` and encodes the whole file.
pub fn encode(ls: &LevelSet) -> std::result::Result<Vec<u8>, String> {
    let [nx, ny, nz] = ls.dims;
    if nx.checked_mul(ny).and_then(|n| n.checked_mul(nz)) != Some(ls.values.len()) {
        return Err(format!(
            "{} values for a {nx}×{ny}×{nz} grid",
            ls.values.len()
        ));
    }
    if ls
        .dims
        .iter()
        .any(|&n| n == 0 || n > (i32::MAX as usize) / 2)
    {
        return Err(format!("grid of {nx}×{ny}×{nz} nodes"));
    }
    if ls.spacing.iter().any(|&h| !(h.is_finite() && h > 0.0))
        || ls.origin.iter().any(|o| !o.is_finite())
    {
        return Err("spacing and origin must be finite, spacing positive".into());
    }
    let bg = ls.background();
    let value = |x: usize, y: usize, z: usize| -> (f32, bool) {
        if x >= nx || y >= ny || z >= nz {
            return (bg, false);
        }
        let v = ls.values[x + nx * (y + ny * z)];
        if v.abs() < bg {
            (v, true)
        } else if v < 0.0 {
            (-bg, false)
        } else {
            (bg, false)
        }
    };
    let leaf = |o: [usize; 3]| -> Block<Leaf> {
        // on the stack: most blocks hold no active voxel and are dropped
        let mut active = [0u64; 8];
        let mut values = [0f32; 512];
        let (mut any_active, mut any_in, mut any_out) = (false, false, false);
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..8 {
                    let n = (i << 6) | (j << 3) | k;
                    let (v, a) = value(o[0] + i, o[1] + j, o[2] + k);
                    values[n] = v;
                    if a {
                        active[n >> 6] |= 1 << (n & 63);
                        any_active = true;
                    } else if v < 0.0 {
                        any_in = true;
                    } else {
                        any_out = true;
                    }
                }
            }
        }
        match (any_active, any_in, any_out) {
            (false, true, false) => Block::Inside,
            (false, false, _) => Block::Outside,
            _ => Block::Node(Leaf {
                active,
                values: Box::new(values),
            }),
        }
    };
    // an internal node of 2^log slots per axis over children of `span` voxels each
    fn internal<C>(
        o: [usize; 3],
        log: usize,
        span: usize,
        dims: [usize; 3],
        bg: f32,
        child: &dyn Fn([usize; 3]) -> Block<C>,
    ) -> Block<Internal<C>> {
        let n = 1usize << log;
        let mut node = Internal {
            children: Vec::new(),
            tiles: vec![bg; n * n * n],
        };
        let (mut any_in, mut any_out) = (false, false);
        for slot in 0..n * n * n {
            let (i, j, k) = (slot >> (2 * log), (slot >> log) & (n - 1), slot & (n - 1));
            let co = [o[0] + i * span, o[1] + j * span, o[2] + k * span];
            if co[0] >= dims[0] || co[1] >= dims[1] || co[2] >= dims[2] {
                any_out = true;
                continue;
            }
            match child(co) {
                Block::Outside => any_out = true,
                Block::Inside => {
                    node.tiles[slot] = -bg;
                    any_in = true;
                }
                Block::Node(c) => {
                    node.tiles[slot] = 0.0;
                    node.children.push((slot, c));
                }
            }
        }
        match (node.children.is_empty(), any_in, any_out) {
            (true, true, false) => Block::Inside,
            (true, false, _) => Block::Outside,
            _ => Block::Node(node),
        }
    }
    let lower = |o: [usize; 3]| internal(o, 4, 8, ls.dims, bg, &leaf);
    let upper = |o: [usize; 3]| internal(o, 5, 128, ls.dims, bg, &lower);
    // the root's table, in OpenVDB's key order (x, then y, then z)
    let mut root: Vec<([i32; 3], Block<Upper>)> = Vec::new();
    for x in (0..nx).step_by(4096) {
        for y in (0..ny).step_by(4096) {
            for z in (0..nz).step_by(4096) {
                let b = upper([x, y, z]);
                if !matches!(b, Block::Outside) {
                    root.push(([x as i32, y as i32, z as i32], b));
                }
            }
        }
    }
    Ok(write_file(ls, bg, &root))
}

/// Little-endian writes into a growing buffer.
struct Out(Vec<u8>);

impl Out {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i64(&mut self, v: i64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn words(&mut self, w: &[u64]) {
        for x in w {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    /// io::writeString: a u32 length, then the bytes.
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.0.extend_from_slice(s.as_bytes());
    }
    fn vec3(&mut self, v: [f64; 3]) {
        v.iter().for_each(|&x| self.f64(x));
    }
    /// One metadata entry: name, type name, u32 size, value.
    fn meta(&mut self, name: &str, ty: &str, value: &[u8]) {
        self.string(name);
        self.string(ty);
        self.u32(value.len() as u32);
        self.0.extend_from_slice(value);
    }
    /// io::writeCompressedValues with COMPRESS_ACTIVE_MASK for a buffer whose inactive values
    /// (outside `child` slots) are ±`bg`: the per-buffer flag, the mask selecting +bg where both
    /// signs occur, then the active values.
    fn values(&mut self, values: &[f32], active: &[u64], child: Option<&[u64]>, bg: f32) {
        let on = |m: &[u64], i: usize| m[i >> 6] >> (i & 63) & 1 == 1;
        let is_child = |i: usize| child.is_some_and(|c| on(c, i));
        let (mut plus, mut minus) = (false, false);
        let mut select = vec![0u64; active.len()];
        for (i, &v) in values.iter().enumerate() {
            if on(active, i) || is_child(i) {
                continue;
            }
            if v == bg {
                plus = true;
                select[i >> 6] |= 1 << (i & 63);
            } else {
                debug_assert_eq!(v, -bg, "an inactive level-set value is ±background");
                minus = true;
            }
        }
        match (plus, minus) {
            (_, false) => self.u8(NO_MASK_OR_INACTIVE_VALS),
            (false, true) => self.u8(NO_MASK_AND_MINUS_BG),
            (true, true) => {
                self.u8(MASK_AND_NO_INACTIVE_VALS);
                self.words(&select);
            }
        }
        for (i, &v) in values.iter().enumerate() {
            if on(active, i) {
                self.f32(v);
            }
        }
    }
}

/// Masks of an internal node: which slots hold children (no tile is active).
fn child_mask<C>(node: &Internal<C>) -> Vec<u64> {
    let mut m = vec![0u64; node.tiles.len() / 64];
    for (slot, _) in &node.children {
        m[slot >> 6] |= 1 << (slot & 63);
    }
    m
}

fn write_file(ls: &LevelSet, bg: f32, root: &[([i32; 3], Block<Upper>)]) -> Vec<u8> {
    let mut o = Out(Vec::new());
    // the header
    o.i64(MAGIC);
    o.u32(FILE_VERSION);
    o.u32(LIBRARY_VERSION.0);
    o.u32(LIBRARY_VERSION.1);
    // grid offsets follow; the UUID; no file metadata
    o.u8(1);
    o.0.extend_from_slice(uuid(ls).as_bytes());
    o.u32(0);
    // one grid; its descriptor: unique name, type, instance parent, then its three stream offsets
    o.i32(1);
    o.string(ls.name);
    o.string(GRID_TYPE);
    o.string("");
    let offsets_at = o.0.len();
    o.i64(0);
    o.i64(0);
    o.i64(0);
    let grid_pos = o.0.len();
    o.u32(COMPRESS_ACTIVE_MASK);
    // the leaves in the order the topology and the buffers list them
    let leaves: Vec<&Leaf> = root
        .iter()
        .filter_map(|(_, b)| match b {
            Block::Node(u) => Some(u),
            _ => None,
        })
        .flat_map(|u| {
            u.children
                .iter()
                .flat_map(|(_, l)| l.children.iter().map(|(_, f)| f))
        })
        .collect();
    // the grid's metadata, in name order as OpenVDB's MetaMap keeps it
    let (bbox, count) = active_bbox(root);
    let mut meta: Vec<(&str, &str, Vec<u8>)> = vec![
        ("class", "string", b"level set".to_vec()),
        ("creator", "string", ls.creator.as_bytes().to_vec()),
        (
            "file_voxel_count",
            "int64",
            (count as i64).to_le_bytes().to_vec(),
        ),
        ("name", "string", ls.name.as_bytes().to_vec()),
    ];
    if let Some((lo, hi)) = bbox {
        let v3 = |c: [i32; 3]| c.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        meta.push(("file_bbox_max", "vec3i", v3(hi)));
        meta.push(("file_bbox_min", "vec3i", v3(lo)));
    }
    meta.sort_by(|a, b| a.0.cmp(b.0));
    o.u32(meta.len() as u32);
    for (name, ty, v) in &meta {
        o.meta(name, ty, v);
    }
    // the transform: index (i, j, k) → origin + spacing·(i, j, k)
    let s = ls.spacing;
    let uniform = s.iter().all(|&h| (h - s[0]).abs() <= 1e-12 * s[0]);
    o.string(if uniform {
        "UniformScaleTranslateMap"
    } else {
        "ScaleTranslateMap"
    });
    o.vec3(ls.origin);
    o.vec3(s);
    o.vec3(s);
    o.vec3(s.map(|h| 1.0 / h));
    o.vec3(s.map(|h| 1.0 / (h * h)));
    o.vec3(s.map(|h| 0.5 / h));
    // the topology: buffer count, the root (background, tiles, children), nodes depth first
    o.i32(1);
    o.f32(bg);
    let tiles = root
        .iter()
        .filter(|(_, b)| matches!(b, Block::Inside))
        .count();
    o.u32(tiles as u32);
    o.u32((root.len() - tiles) as u32);
    for (key, _) in root.iter().filter(|(_, b)| matches!(b, Block::Inside)) {
        key.iter().for_each(|&c| o.i32(c));
        o.f32(-bg);
        o.u8(0);
    }
    for (key, b) in root {
        let Block::Node(up) = b else { continue };
        key.iter().for_each(|&c| o.i32(c));
        let cm = child_mask(up);
        o.words(&cm);
        o.words(&vec![0u64; cm.len()]);
        o.values(&up.tiles, &vec![0u64; cm.len()], Some(&cm), bg);
        for (_, low) in &up.children {
            let cm = child_mask(low);
            o.words(&cm);
            o.words(&vec![0u64; cm.len()]);
            o.values(&low.tiles, &vec![0u64; cm.len()], Some(&cm), bg);
            for (_, leaf) in &low.children {
                o.words(&leaf.active);
            }
        }
    }
    // the buffers: each leaf's mask again and its values, in the same order
    let block_pos = o.0.len();
    for leaf in &leaves {
        o.words(&leaf.active);
        o.values(&leaf.values[..], &leaf.active, None, bg);
    }
    let end_pos = o.0.len();
    for (k, v) in [grid_pos, block_pos, end_pos].into_iter().enumerate() {
        let at = offsets_at + 8 * k;
        o.0[at..at + 8].copy_from_slice(&(v as i64).to_le_bytes());
    }
    o.0
}

/// An index-space box: its lowest and highest voxel.
type IndexBox = ([i32; 3], [i32; 3]);

/// The index bounding box of the active voxels and their number.
fn active_bbox(root: &[([i32; 3], Block<Upper>)]) -> (Option<IndexBox>, u64) {
    let (mut lo, mut hi, mut count) = ([i32::MAX; 3], [i32::MIN; 3], 0u64);
    for (key, b) in root {
        let Block::Node(up) = b else { continue };
        for (s5, low) in &up.children {
            let o5 = [s5 >> 10, (s5 >> 5) & 31, s5 & 31];
            for (s4, leaf) in &low.children {
                let o4 = [s4 >> 8, (s4 >> 4) & 15, s4 & 15];
                for n in 0..512 {
                    if leaf.active[n >> 6] >> (n & 63) & 1 == 0 {
                        continue;
                    }
                    let l = [n >> 6, (n >> 3) & 7, n & 7];
                    let c: [i32; 3] =
                        std::array::from_fn(|a| key[a] + (o5[a] * 128 + o4[a] * 8 + l[a]) as i32);
                    for a in 0..3 {
                        lo[a] = lo[a].min(c[a]);
                        hi[a] = hi[a].max(c[a]);
                    }
                    count += 1;
                }
            }
        }
    }
    ((count > 0).then_some((lo, hi)), count)
}

/// A UUID string (8-4-4-4-12 hex digits) from a hash of the grid: equal grids, equal files.
fn uuid(ls: &LevelSet) -> String {
    let mut h = [0xcbf2_9ce4_8422_2325u64, 0x6c62_272e_07bb_0142u64];
    let mut feed = |bytes: &[u8]| {
        for &b in bytes {
            for (k, x) in h.iter_mut().enumerate() {
                *x = (*x ^ b as u64).wrapping_mul(0x0100_0000_01b3 + 2 * k as u64);
            }
        }
    };
    feed(ls.name.as_bytes());
    for d in ls.dims {
        feed(&(d as u64).to_le_bytes());
    }
    for v in ls.origin.iter().chain(&ls.spacing) {
        feed(&v.to_le_bytes());
    }
    for v in ls.values {
        feed(&v.to_le_bytes());
    }
    let hex = format!("{:016x}{:016x}", h[0], h[1]);
    format!(
        "{}-{}-{}-{}-{}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}

/// Writes `ls` to `path` atomically.
pub fn write_level_set(path: &Path, ls: &LevelSet) -> Result<()> {
    let bytes = encode(ls).map_err(|m| IoError::format(path, &m))?;
    write_atomic(path, |w| w.write_all(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sphere of radius `r` centred at `c`: φ = |x − c| − r on a grid of `n` nodes per axis.
    fn sphere(n: [usize; 3], origin: [f64; 3], h: [f64; 3], c: [f64; 3], r: f64) -> Vec<f32> {
        let mut v = Vec::with_capacity(n[0] * n[1] * n[2]);
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let p = [i, j, k].map(|x| x as f64);
                    let d: f64 = (0..3)
                        .map(|a| (origin[a] + h[a] * p[a] - c[a]).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    v.push((d - r) as f32);
                }
            }
        }
        v
    }

    fn read(bytes: &[u8], name: &str) -> vdb_rs::Grid<f32> {
        let mut r = vdb_rs::VdbReader::new(std::io::Cursor::new(bytes.to_vec())).unwrap();
        assert_eq!(r.available_grids(), vec![name.to_string()]);
        r.read_grid::<f32>(name).unwrap()
    }

    #[test]
    fn vdb_rs_reads_back_every_active_voxel_and_the_transform() {
        // 150 nodes along x: two lower internal nodes and leaves cut by the grid's end
        let (n, o, h) = ([150, 37, 41], [-0.4, 0.1, -0.2], [0.01; 3]);
        let (c, r) = ([0.35, 0.28, 0.0], 0.15);
        let values = sphere(n, o, h, c, r);
        let ls = LevelSet {
            name: "surface",
            dims: n,
            origin: o,
            spacing: h,
            values: &values,
            creator: "test",
        };
        let bg = ls.background();
        assert!((bg - 0.03).abs() < 1e-7);
        let bytes = encode(&ls).unwrap();
        let g = read(&bytes, "surface");
        let mut seen = 0usize;
        for (p, v, level) in g.iter() {
            assert!(level == vdb_rs::VdbLevel::Voxel, "no active tiles");
            let [i, j, k] = [p.x, p.y, p.z].map(|x| x as usize);
            let ours = values[i + n[0] * (j + n[1] * k)];
            assert_eq!(v, ours, "voxel ({i}, {j}, {k})");
            assert!(ours.abs() < bg);
            seen += 1;
        }
        let want = values.iter().filter(|v| v.abs() < bg).count();
        assert_eq!(seen, want, "active voxels: the band |φ| < 3 voxels");
        assert!(want > 10_000, "a real band: {want}");
        match g.transform {
            vdb_rs::Map::ScaleTranslateMap {
                translation,
                voxel_size,
                ..
            } => {
                assert_eq!(translation.to_array(), o);
                assert_eq!(voxel_size.to_array(), h);
            }
            other => panic!("transform {other:?}"),
        }
        assert_eq!(g.descriptor.voxel_count().unwrap(), want as i64);
        assert_eq!(g.descriptor.grid_type, GRID_TYPE);
        // equal grids give equal files (the UUID comes from the content)
        assert_eq!(bytes, encode(&ls).unwrap());
    }

    #[test]
    fn only_the_band_s_blocks_become_leaves() {
        // a slab of liquid below y = 0.5 filling a 64³ box: leaves only where the band is (the
        // inactive values themselves, ±background, are checked with OpenVDB's own reader in
        // test_vdb: vdb-rs reads them as zero)
        let n = [64usize; 3];
        let h = 1.0 / 63.0;
        let mut values = Vec::new();
        for _k in 0..64 {
            for j in 0..64 {
                for _i in 0..64 {
                    values.push((j as f64 * h - 0.5) as f32);
                }
            }
        }
        let ls = LevelSet {
            name: "slab",
            dims: n,
            origin: [0.0; 3],
            spacing: [h; 3],
            values: &values,
            creator: "test",
        };
        let g = read(&encode(&ls).unwrap(), "slab");
        let root = &g.tree.root_nodes;
        assert_eq!(root.len(), 1);
        let upper = &root[0];
        assert_eq!(upper.nodes.len(), 1, "one lower node covers 64³");
        let lower = upper.nodes.values().next().unwrap();
        // φ crosses 0 at y = 31.5 cells and the band reaches 3 cells: the leaf rows j = 3
        // (y 24..31) and 4 (32..39) of the 8 × 8 leaf columns hold active voxels
        assert_eq!(lower.nodes.len(), 128);
        for slot in 0..4096usize {
            let (i, j, k) = (slot >> 8, (slot >> 4) & 15, slot & 15);
            let want = i < 8 && k < 8 && (j == 3 || j == 4);
            assert_eq!(lower.child_mask[slot], want, "leaf ({i}, {j}, {k})");
        }
        for leaf in lower.nodes.values() {
            for (n, &v) in leaf.buffer.iter().enumerate() {
                let y = leaf.origin.y as usize + ((n >> 3) & 7);
                let want = values[64 * y];
                assert_eq!(leaf.value_mask[n], want.abs() < ls.background(), "y = {y}");
                if leaf.value_mask[n] {
                    assert_eq!(v, want);
                }
            }
        }
    }

    #[test]
    fn uniform_spacing_writes_a_uniform_map_and_bad_grids_are_refused() {
        let values = sphere([20; 3], [0.0; 3], [0.05; 3], [0.5; 3], 0.3);
        let ls = LevelSet {
            name: "s",
            dims: [20; 3],
            origin: [0.0; 3],
            spacing: [0.05; 3],
            values: &values,
            creator: "test",
        };
        let bytes = encode(&ls).unwrap();
        let name = b"UniformScaleTranslateMap";
        assert!(bytes.windows(name.len()).any(|w| w == name));
        // OpenVDB's header: magic, version 224, offsets flag, a 36-character UUID
        assert_eq!(&bytes[0..8], &[0x20, 0x42, 0x44, 0x56, 0, 0, 0, 0]);
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 224);
        assert_eq!(bytes[20], 1);
        let uuid = std::str::from_utf8(&bytes[21..57]).unwrap();
        assert_eq!(uuid.matches('-').count(), 4);
        let short = LevelSet {
            values: &values[1..],
            ..ls
        };
        assert!(encode(&short)
            .unwrap_err()
            .contains("values for a 20×20×20 grid"));
        let flat = LevelSet {
            spacing: [0.05, 0.0, 0.05],
            ..ls
        };
        assert!(encode(&flat).is_err());
    }
}
