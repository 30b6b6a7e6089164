//! Greedy farthest-point sampling (FPS), exact.
//!
//! The authors reduce the ≈17,408-point hand cloud (and the baselines reduce
//! the cropped scene cloud) to 1024 points by the textbook greedy loop: keep
//! every point's squared distance to the nearest selected point, select the
//! point whose distance is largest, repeat. This module returns exactly the
//! indices of that loop (squared distances in `f32`, summed x, y, z in that
//! order; ties go to the lowest index), only faster:
//!
//! - Points are reordered along a Morton curve and packed into buckets of
//!   32 structure-of-arrays lanes, and consecutive buckets into groups of
//!   16. Buckets and groups keep their
//!   bounding box and the largest stored distance among their points.
//! - When a point is selected, a group or bucket whose box is at least as
//!   far from it as its largest stored distance cannot change (no point in
//!   it gets closer than what it already has), so it is skipped. After the
//!   first few dozen selections almost everything is skipped on every step
//!   (on a hand-like cloud, under 5% of the bucket updates of the plain
//!   loop are run); the buckets that are updated run a fixed-width loop that
//!   LLVM turns into SIMD.
//! - The box bound is computed with the same `f32` operations as the point
//!   distances. Rounding is monotonic, so the bound never exceeds a distance
//!   it bounds and a skip never changes a result: the output is identical
//!   to the textbook loop's, not an approximation of it.
//!
//! No runtime CPU dispatch (`multiversion`): with the work pruned this far,
//! what is left is per-step bookkeeping over a few dozen boxes, not wide
//! arithmetic. Built for AVX2 the hand-like 17,408 → 1024 case ran in the
//! same 1.2–1.9 ms as the SSE2 baseline (medians of three interleaved runs
//! each on the shared 2-core machine), and the 32k-point scene cloud too;
//! only the plain loop below gained (9.0 → 7.7 ms), and it is 7× slower
//! than the pruned one either way.

use crate::Point;

/// Points per bucket: two AVX-512 or four AVX2 registers per coordinate,
/// wide enough to amortise the per-bucket bookkeeping, small enough that the
/// boxes stay tight and most buckets are skipped.
const LANES_PER_BUCKET: usize = 32;

/// Buckets per group: the per-step scan touches every group's box and only
/// the buckets of groups that are not skipped.
const BUCKETS_PER_GROUP: usize = 16;

/// Lanes of the per-lane maxima in the reductions.
const REDUCTION_LANES: usize = 8;

/// Morton code resolution: 10 bits per axis fills 30 bits of a `u32`.
const MORTON_BITS_PER_AXIS: u32 = 10;

/// Radix sort digit width for the 30-bit Morton codes (three passes).
const RADIX_BITS: u32 = 10;

/// Smaller clouds take the plain loop: with a handful of buckets there is
/// little to skip.
const MIN_POINTS_FOR_BUCKETS: usize = 4 * LANES_PER_BUCKET;

/// Distance given to padding lanes: below every real squared distance
/// (which are ≥ 0), so a padding lane is never a bucket's maximum.
const PADDING_DISTANCE2: f32 = -1.0;

/// Selects `min(n, points.len())` points by greedy farthest-point sampling
/// and returns their indices in selection order, the first being `start`.
///
/// The result is the textbook O(len·n) loop's, index for index: Euclidean
/// distance, squared in `f32`; among equally far points the lowest index
/// wins. A `start` past the end is taken modulo `points.len()`. Non-finite
/// coordinates do not panic; they behave as in the textbook loop (a NaN
/// distance never replaces a stored one), which callers should not rely
/// on: validate clouds before sampling.
pub fn farthest_point_sampling(points: &[Point], n: usize, start: usize) -> Vec<usize> {
    let count = n.min(points.len());
    if count == 0 {
        return Vec::new();
    }
    let start = start % points.len();
    // Bucket lanes carry `u32` indices; a cloud too large for that (tens of
    // gigabytes) takes the plain loop.
    if points.len() < MIN_POINTS_FOR_BUCKETS || u32::try_from(points.len()).is_err() {
        return flat_farthest_point_sampling(points, count, start);
    }
    BucketedCloud::new(points).sample(points, count, start)
}

/// The textbook loop over structure-of-arrays copies: update and arg-max
/// fused in one pass over fixed-width chunks with per-lane best value and
/// chunk number. Per lane, chunk numbers only grow, so a strict `>` keeps
/// the lowest index among equals; the lanes are then merged on (value,
/// index). Used for clouds too small for buckets, and for clouds too large
/// for their `u32` lane indices, where the chunk number is `usize`.
fn flat_farthest_point_sampling(points: &[Point], count: usize, start: usize) -> Vec<usize> {
    if u32::try_from(points.len() / REDUCTION_LANES).is_ok() {
        flat_farthest_point_sampling_with::<u32>(points, count, start)
    } else {
        flat_farthest_point_sampling_with::<usize>(points, count, start)
    }
}

/// A chunk counter for the per-lane arg-max: `u32` vectorises alongside
/// the `f32` lanes; `usize` is there for clouds too large to count in it.
trait ChunkNumber: Copy {
    const ZERO: Self;
    fn next(self) -> Self;
    fn get(self) -> usize;
}

impl ChunkNumber for u32 {
    const ZERO: Self = 0;
    #[inline(always)]
    fn next(self) -> Self {
        self.wrapping_add(1)
    }
    #[inline(always)]
    fn get(self) -> usize {
        self as usize
    }
}

impl ChunkNumber for usize {
    const ZERO: Self = 0;
    #[inline(always)]
    fn next(self) -> Self {
        self.wrapping_add(1)
    }
    #[inline(always)]
    fn get(self) -> usize {
        self
    }
}

fn flat_farthest_point_sampling_with<Chunk: ChunkNumber>(
    points: &[Point],
    count: usize,
    start: usize,
) -> Vec<usize> {
    let x_m: Vec<f32> = points.iter().map(|p| p[0]).collect();
    let y_m: Vec<f32> = points.iter().map(|p| p[1]).collect();
    let z_m: Vec<f32> = points.iter().map(|p| p[2]).collect();
    let mut min_distance2 = vec![f32::INFINITY; points.len()];
    let mut selected = Vec::with_capacity(count);
    let mut current = start;
    selected.push(current);
    while selected.len() < count {
        current = flat_step::<Chunk>(&x_m, &y_m, &z_m, &mut min_distance2, points[current]);
        selected.push(current);
    }
    selected
}

/// One selection step of the plain loop: lowers the stored distances to the
/// selection `s` and returns the index of the largest. Kept out of line: in
/// the caller's body LLVM left the lanes scalar, at half the speed.
#[inline(never)]
fn flat_step<Chunk: ChunkNumber>(
    x_m: &[f32],
    y_m: &[f32],
    z_m: &[f32],
    min_distance2: &mut [f32],
    s: Point,
) -> usize {
    const L: usize = REDUCTION_LANES;
    let [sx, sy, sz] = s;
    let mut lane_best = [f32::NEG_INFINITY; L];
    let mut lane_chunk = [Chunk::ZERO; L];
    let (xs, x_tail) = x_m.as_chunks::<L>();
    let (ys, y_tail) = y_m.as_chunks::<L>();
    let (zs, z_tail) = z_m.as_chunks::<L>();
    let (stored, stored_tail) = min_distance2.as_chunks_mut::<L>();
    let full = xs.len() * L;
    let chunks = xs.iter().zip(ys).zip(zs).zip(stored.iter_mut());
    let mut chunk = Chunk::ZERO;
    for (((xs, ys), zs), stored) in chunks {
        for lane in 0..L {
            let d2 = squared_distance(xs[lane], ys[lane], zs[lane], sx, sy, sz);
            let kept = if d2 < stored[lane] { d2 } else { stored[lane] };
            stored[lane] = kept;
            let better = kept > lane_best[lane];
            lane_best[lane] = if better { kept } else { lane_best[lane] };
            lane_chunk[lane] = if better { chunk } else { lane_chunk[lane] };
        }
        chunk = chunk.next();
    }
    let mut best = (f32::NEG_INFINITY, usize::MAX);
    for lane in 0..L {
        // Lanes that saw no chunk keep −∞ and never win.
        let index = lane_chunk[lane].get() * L + lane;
        let value = lane_best[lane];
        if value > best.0 || (value == best.0 && index < best.1) {
            best = (value, index);
        }
    }
    let tail = x_tail
        .iter()
        .zip(y_tail)
        .zip(z_tail)
        .zip(stored_tail.iter_mut());
    for (offset, (((&x, &y), &z), stored)) in tail.enumerate() {
        let d2 = squared_distance(x, y, z, sx, sy, sz);
        if d2 < *stored {
            *stored = d2;
        }
        // Tail indices exceed every chunk index: strictly greater only.
        if *stored > best.0 {
            best = (*stored, full + offset);
        }
    }
    best.1
}

/// The one distance formula of this module; the box bound repeats its
/// operations in the same order so that the bound rounds the same way.
#[inline(always)]
fn squared_distance(x: f32, y: f32, z: f32, sx: f32, sy: f32, sz: f32) -> f32 {
    let dx = x - sx;
    let dy = y - sy;
    let dz = z - sz;
    dx * dx + dy * dy + dz * dz
}

/// Distance along one axis from `s` to the interval `[lo, hi]` (0 inside),
/// by the same subtraction a point distance would round.
#[inline(always)]
fn axis_gap(lo: f32, hi: f32, s: f32) -> f32 {
    let below = lo - s;
    let above = s - hi;
    let gap = if below > above { below } else { above };
    if gap > 0.0 { gap } else { 0.0 }
}

#[inline(always)]
fn max_f32(a: f32, b: f32) -> f32 {
    if b > a { b } else { a }
}

/// Largest value of a slice, by per-lane maxima that vectorise.
fn max_of(values: &[f32]) -> f32 {
    let mut lane_max = [f32::NEG_INFINITY; REDUCTION_LANES];
    let chunks = values.chunks_exact(REDUCTION_LANES);
    let tail = chunks.remainder();
    for chunk in chunks {
        for (m, &v) in lane_max.iter_mut().zip(chunk) {
            *m = max_f32(*m, v);
        }
    }
    lane_max
        .iter()
        .chain(tail)
        .fold(f32::NEG_INFINITY, |m, &v| max_f32(m, v))
}

/// One bucket's points as structure-of-arrays lanes. Unused lanes repeat
/// the bucket's first point (so they leave the box unchanged) with
/// [`PADDING_DISTANCE2`] and index `u32::MAX`.
#[derive(Clone)]
struct Bucket {
    x_m: [f32; LANES_PER_BUCKET],
    y_m: [f32; LANES_PER_BUCKET],
    z_m: [f32; LANES_PER_BUCKET],
    min_distance2: [f32; LANES_PER_BUCKET],
    index: [u32; LANES_PER_BUCKET],
}

impl Bucket {
    /// Lowers every lane's stored distance to the new selection and returns
    /// the bucket's largest stored distance.
    #[inline(always)]
    fn update(&mut self, sx: f32, sy: f32, sz: f32) -> f32 {
        for lane in 0..LANES_PER_BUCKET {
            let d2 = squared_distance(self.x_m[lane], self.y_m[lane], self.z_m[lane], sx, sy, sz);
            let stored = self.min_distance2[lane];
            self.min_distance2[lane] = if d2 < stored { d2 } else { stored };
        }
        // A second pass over the lanes (still in registers or L1) keeps
        // both loops plain enough to vectorise.
        max_of(&self.min_distance2)
    }

    /// The lowest point index whose stored distance is `value` (lanes are
    /// in Morton order, not index order), `u32::MAX` if none is.
    fn lowest_index_at(&self, value: f32) -> u32 {
        let mut lowest = u32::MAX;
        for (&d2, &index) in self.min_distance2.iter().zip(&self.index) {
            let candidate = if d2 == value { index } else { u32::MAX };
            lowest = lowest.min(candidate);
        }
        lowest
    }
}

/// Axis-aligned boxes as separate coordinate arrays, so that the bound to
/// many boxes vectorises.
#[derive(Default)]
struct Boxes {
    min_x_m: Vec<f32>,
    min_y_m: Vec<f32>,
    min_z_m: Vec<f32>,
    max_x_m: Vec<f32>,
    max_y_m: Vec<f32>,
    max_z_m: Vec<f32>,
}

impl Boxes {
    fn push(&mut self, lo: [f32; 3], hi: [f32; 3]) {
        self.min_x_m.push(lo[0]);
        self.min_y_m.push(lo[1]);
        self.min_z_m.push(lo[2]);
        self.max_x_m.push(hi[0]);
        self.max_y_m.push(hi[1]);
        self.max_z_m.push(hi[2]);
    }

    /// Squared distances from `s` to the boxes `range`, written to `out`;
    /// the operations of [`squared_distance`], so each rounds no higher
    /// than a distance from `s` to any point in its box.
    fn distances2(&self, range: std::ops::Range<usize>, s: Point, out: &mut [f32]) {
        let boxes = self.min_x_m[range.clone()]
            .iter()
            .zip(&self.min_y_m[range.clone()])
            .zip(&self.min_z_m[range.clone()])
            .zip(&self.max_x_m[range.clone()])
            .zip(&self.max_y_m[range.clone()])
            .zip(&self.max_z_m[range]);
        for (d2, (((((&x0, &y0), &z0), &x1), &y1), &z1)) in out.iter_mut().zip(boxes) {
            let dx = axis_gap(x0, x1, s[0]);
            let dy = axis_gap(y0, y1, s[1]);
            let dz = axis_gap(z0, z1, s[2]);
            *d2 = dx * dx + dy * dy + dz * dz;
        }
    }
}

/// The cloud reordered into buckets and groups of buckets.
struct BucketedCloud {
    buckets: Vec<Bucket>,
    bucket_boxes: Boxes,
    bucket_max_distance2: Vec<f32>,
    group_boxes: Boxes,
    group_max_distance2: Vec<f32>,
    /// Scratch for the per-step box bounds.
    group_box_distance2: Vec<f32>,
    bucket_box_distance2: [f32; BUCKETS_PER_GROUP],
}

impl BucketedCloud {
    fn new(points: &[Point]) -> Self {
        let order = morton_order(points);
        let bucket_count = order.len().div_ceil(LANES_PER_BUCKET);
        let group_count = bucket_count.div_ceil(BUCKETS_PER_GROUP);
        let mut buckets = Vec::with_capacity(bucket_count);
        let mut bucket_boxes = Boxes::default();
        let mut group_boxes = Boxes::default();
        for group_members in order.chunks(LANES_PER_BUCKET * BUCKETS_PER_GROUP) {
            let mut group_lo = [f32::INFINITY; 3];
            let mut group_hi = [f32::NEG_INFINITY; 3];
            for members in group_members.chunks(LANES_PER_BUCKET) {
                let first = points[members[0] as usize];
                let mut bucket = Bucket {
                    x_m: [first[0]; LANES_PER_BUCKET],
                    y_m: [first[1]; LANES_PER_BUCKET],
                    z_m: [first[2]; LANES_PER_BUCKET],
                    min_distance2: [PADDING_DISTANCE2; LANES_PER_BUCKET],
                    index: [u32::MAX; LANES_PER_BUCKET],
                };
                let mut lo = [f32::INFINITY; 3];
                let mut hi = [f32::NEG_INFINITY; 3];
                for (lane, &index) in members.iter().enumerate() {
                    let p = points[index as usize];
                    bucket.x_m[lane] = p[0];
                    bucket.y_m[lane] = p[1];
                    bucket.z_m[lane] = p[2];
                    bucket.min_distance2[lane] = f32::INFINITY;
                    bucket.index[lane] = index;
                    for axis in 0..3 {
                        // NaN coordinates stay out of the box: their
                        // distances are NaN, never stored, so no bound is
                        // needed for them.
                        if p[axis] < lo[axis] {
                            lo[axis] = p[axis];
                        }
                        if p[axis] > hi[axis] {
                            hi[axis] = p[axis];
                        }
                    }
                }
                for axis in 0..3 {
                    group_lo[axis] = group_lo[axis].min(lo[axis]);
                    group_hi[axis] = group_hi[axis].max(hi[axis]);
                }
                buckets.push(bucket);
                bucket_boxes.push(lo, hi);
            }
            group_boxes.push(group_lo, group_hi);
        }
        BucketedCloud {
            buckets,
            bucket_boxes,
            // Every real lane starts at infinity, as in the textbook loop.
            bucket_max_distance2: vec![f32::INFINITY; bucket_count],
            group_boxes,
            group_max_distance2: vec![f32::INFINITY; group_count],
            group_box_distance2: vec![0.0; group_count],
            bucket_box_distance2: [0.0; BUCKETS_PER_GROUP],
        }
    }

    fn sample(mut self, points: &[Point], count: usize, start: usize) -> Vec<usize> {
        let mut selected = Vec::with_capacity(count);
        let mut current = start;
        selected.push(current);
        while selected.len() < count {
            self.update(points[current]);
            // The arg-max always finds a lane (every group and bucket
            // maximum is one of its lanes' values); stopping short beats
            // panicking if that were ever broken.
            let next = self.argmax() as usize;
            if next >= points.len() {
                break;
            }
            current = next;
            selected.push(current);
        }
        selected
    }

    fn update(&mut self, s: Point) {
        let group_count = self.group_max_distance2.len();
        self.group_boxes
            .distances2(0..group_count, s, &mut self.group_box_distance2);
        for group in 0..group_count {
            // `<`, not `<=`: at equality nothing can get strictly closer. A
            // NaN bound (from a non-finite selection) skips, as every
            // distance to such a point is NaN and would not be stored.
            let may_change = self.group_box_distance2[group] < self.group_max_distance2[group];
            if !may_change {
                continue;
            }
            let first = group * BUCKETS_PER_GROUP;
            let buckets = first..(first + BUCKETS_PER_GROUP).min(self.buckets.len());
            let bounds = &mut self.bucket_box_distance2[..buckets.len()];
            self.bucket_boxes.distances2(buckets.clone(), s, bounds);
            let maxima = &mut self.bucket_max_distance2[buckets.clone()];
            for ((bucket, max), &bound) in self.buckets[buckets]
                .iter_mut()
                .zip(maxima.iter_mut())
                .zip(bounds.iter())
            {
                if bound < *max {
                    *max = bucket.update(s[0], s[1], s[2]);
                }
            }
            self.group_max_distance2[group] = max_of(maxima);
        }
    }

    /// The point with the largest stored distance; among equals the lowest
    /// index, searched only in the groups and buckets holding that value.
    fn argmax(&self) -> u32 {
        let best = max_of(&self.group_max_distance2);
        let mut lowest = u32::MAX;
        for (group, &group_max) in self.group_max_distance2.iter().enumerate() {
            if group_max != best {
                continue;
            }
            let first = group * BUCKETS_PER_GROUP;
            let last = (first + BUCKETS_PER_GROUP).min(self.buckets.len());
            for b in first..last {
                if self.bucket_max_distance2[b] == best {
                    lowest = lowest.min(self.buckets[b].lowest_index_at(best));
                }
            }
        }
        lowest
    }
}

/// Point indices sorted along a Morton (Z-order) curve over the cloud's
/// bounding box, so that consecutive indices are spatially close. Points in
/// one cell keep index order (the sort is stable), which keeps the layout
/// deterministic. Also the bucket order of the contact map's hand cloud.
pub(crate) fn morton_order(points: &[Point]) -> Vec<u32> {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for axis in 0..3 {
            if p[axis].is_finite() {
                lo[axis] = lo[axis].min(p[axis]);
                hi[axis] = hi[axis].max(p[axis]);
            }
        }
    }
    let cells = (1u32 << MORTON_BITS_PER_AXIS) - 1;
    let scale: [f32; 3] = std::array::from_fn(|axis| {
        let extent = hi[axis] - lo[axis];
        if extent > 0.0 && extent.is_finite() {
            cells as f32 / extent
        } else {
            0.0
        }
    });
    let codes: Vec<u32> = points
        .iter()
        .map(|p| {
            let mut code = 0u32;
            for axis in 0..3 {
                // `as` saturates (NaN → 0), so odd coordinates land in an
                // edge cell instead of wrapping.
                let cell = ((p[axis] - lo[axis]) * scale[axis]) as u32;
                code |= spread_bits(cell.min(cells)) << axis;
            }
            code
        })
        .collect();
    radix_sort_indices(&codes)
}

/// Indices `0..codes.len()` stably sorted by their 30-bit code, by three
/// least-significant-digit counting passes (a comparison sort was a tenth of
/// the whole sampling time here).
fn radix_sort_indices(codes: &[u32]) -> Vec<u32> {
    let digits = 1usize << RADIX_BITS;
    let mask = (digits - 1) as u32;
    let mut order: Vec<u32> = (0..codes.len() as u32).collect();
    let mut next = vec![0u32; codes.len()];
    for pass in 0..(3 * MORTON_BITS_PER_AXIS).div_ceil(RADIX_BITS) {
        let shift = pass * RADIX_BITS;
        let mut offsets = vec![0usize; digits + 1];
        for &code in codes {
            offsets[((code >> shift) & mask) as usize + 1] += 1;
        }
        for d in 0..digits {
            offsets[d + 1] += offsets[d];
        }
        for &index in &order {
            let digit = ((codes[index as usize] >> shift) & mask) as usize;
            next[offsets[digit]] = index;
            offsets[digit] += 1;
        }
        std::mem::swap(&mut order, &mut next);
    }
    order
}

/// Spreads the low 10 bits of `v` to every third bit.
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    x = (x | (x << 2)) & 0x0924_9249;
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The textbook loop, written as plainly as possible.
    fn naive_fps(points: &[Point], n: usize, start: usize) -> Vec<usize> {
        let count = n.min(points.len());
        if count == 0 {
            return vec![];
        }
        let mut distance = vec![f32::INFINITY; points.len()];
        let mut out = vec![start];
        let mut current = start;
        while out.len() < count {
            let s = points[current];
            for (i, p) in points.iter().enumerate() {
                let dx = p[0] - s[0];
                let dy = p[1] - s[1];
                let dz = p[2] - s[2];
                let d = dx * dx + dy * dy + dz * dz;
                if d < distance[i] {
                    distance[i] = d;
                }
            }
            let mut best = 0;
            for i in 1..points.len() {
                if distance[i] > distance[best] {
                    best = i;
                }
            }
            current = best;
            out.push(current);
        }
        out
    }

    fn random_cloud(rng: &mut ChaCha8Rng, len: usize, scale: f32) -> Vec<Point> {
        (0..len)
            .map(|_| std::array::from_fn(|_| rng.random_range(-scale..scale)))
            .collect()
    }

    #[test]
    fn matches_naive_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(len, n) in &[
            (1, 1),
            (5, 3),
            (100, 40),
            (127, 127),
            (128, 64),
            (1000, 200),
            (4097, 300),
            (17_408, 256),
        ] {
            let cloud = random_cloud(&mut rng, len, 0.3);
            let start = rng.random_range(0..len);
            assert_eq!(
                farthest_point_sampling(&cloud, n, start),
                naive_fps(&cloud, n, start),
                "len {len}, n {n}, start {start}"
            );
        }
    }

    #[test]
    fn matches_naive_on_clustered_and_flat_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // Dense clusters far apart, and a flat sheet (zero extent in z):
        // uneven buckets and a degenerate Morton axis.
        let mut clusters = Vec::new();
        for c in 0..6 {
            let centre = [c as f32 * 2.0, (c % 2) as f32, -(c as f32)];
            for _ in 0..500 {
                let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-0.01..0.01));
                clusters.push([centre[0] + d[0], centre[1] + d[1], centre[2] + d[2]]);
            }
        }
        assert_eq!(
            farthest_point_sampling(&clusters, 600, 0),
            naive_fps(&clusters, 600, 0)
        );
        let sheet: Vec<Point> = (0..2000)
            .map(|_| {
                [
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    0.5,
                ]
            })
            .collect();
        assert_eq!(
            farthest_point_sampling(&sheet, 500, 3),
            naive_fps(&sheet, 500, 3)
        );
    }

    #[test]
    fn ties_go_to_the_lowest_index() {
        // A grid has many equal distances; duplicates make whole groups tie,
        // and asking for more points than are distinct forces zero-distance
        // ties among already selected points.
        let mut grid = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..4 {
                    grid.push([i as f32 * 0.125, j as f32 * 0.25, k as f32 * 0.5]);
                }
            }
        }
        let doubled: Vec<Point> = grid.iter().chain(grid.iter()).copied().collect();
        for start in [0, 17, 255, 300] {
            assert_eq!(
                farthest_point_sampling(&doubled, 400, start),
                naive_fps(&doubled, 400, start)
            );
        }
        assert_eq!(
            farthest_point_sampling(&grid, 256, 5),
            naive_fps(&grid, 256, 5)
        );
    }

    #[test]
    fn n_at_least_len_returns_every_point_once_for_distinct_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let cloud = random_cloud(&mut rng, 300, 1.0);
        let mut picked = farthest_point_sampling(&cloud, 10_000, 0);
        assert_eq!(picked.len(), 300);
        assert_eq!(picked, naive_fps(&cloud, 300, 0));
        picked.sort_unstable();
        assert_eq!(picked, (0..300).collect::<Vec<_>>());
    }

    #[test]
    fn starts_at_start_and_handles_empty_and_zero() {
        let cloud = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.2, 0.0, 0.0]];
        assert_eq!(farthest_point_sampling(&cloud, 2, 2), vec![2, 1]);
        assert_eq!(farthest_point_sampling(&cloud, 3, 0), vec![0, 1, 2]);
        assert_eq!(farthest_point_sampling(&cloud, 1, 5), vec![2]);
        assert!(farthest_point_sampling(&cloud, 0, 0).is_empty());
        assert!(farthest_point_sampling(&[], 10, 0).is_empty());
    }

    #[test]
    fn flat_and_bucketed_kernels_agree_with_non_finite_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut cloud = random_cloud(&mut rng, 600, 1.0);
        cloud[10] = [f32::NAN, 0.0, 0.0];
        cloud[400] = [f32::INFINITY, 1.0, 0.0];
        let expected = naive_fps(&cloud, 50, 0);
        assert_eq!(farthest_point_sampling(&cloud, 50, 0), expected);
        assert_eq!(flat_farthest_point_sampling(&cloud, 50, 0), expected);
    }
}
