//! Row-parallel loops with a fixed partition of the work (each row is computed by one
//! call, whatever the thread count), so results are bit-identical with 1 or N threads.
//! Small planes run sequentially: a rayon hand-off costs more than they do.

use rayon::prelude::*;

/// Planes with fewer pixels than this are processed on the calling thread (per-pixel
/// work of a few nanoseconds: a rayon hand-off costs about as much as such a plane).
#[cfg(not(test))]
const PARALLEL_MIN_PIXELS: usize = 24 * 1024;
/// The same for stages with about a hundred nanoseconds of work per pixel (the patch
/// search).
#[cfg(not(test))]
const PARALLEL_MIN_PIXELS_HEAVY: usize = 2 * 1024;
/// Lower under test, so that the small test images take the parallel paths too.
#[cfg(test)]
const PARALLEL_MIN_PIXELS: usize = 1024;
#[cfg(test)]
const PARALLEL_MIN_PIXELS_HEAVY: usize = 256;

/// Whether a plane of `pixels` pixels is worth splitting over threads: it is large
/// enough and the current rayon pool has more than one thread.
pub(crate) fn use_parallel(pixels: usize) -> bool {
    pixels >= PARALLEL_MIN_PIXELS && rayon::current_num_threads() > 1
}

/// [`use_parallel`] for stages with heavy per-pixel work.
pub(crate) fn use_parallel_heavy(pixels: usize) -> bool {
    pixels >= PARALLEL_MIN_PIXELS_HEAVY && rayon::current_num_threads() > 1
}

/// Rows handed to one rayon task at least (keeps the per-task overhead small).
const MIN_ROWS_PER_TASK: usize = 4;

/// Calls `f(row_index, row)` for every `row_len`-sized chunk of `data`, in parallel when
/// `parallel` is set. `f` must depend only on its row index and the data it is given.
pub(crate) fn for_each_row<T, F>(data: &mut [T], row_len: usize, parallel: bool, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if row_len == 0 {
        return;
    }
    if parallel {
        data.par_chunks_mut(row_len)
            .with_min_len(MIN_ROWS_PER_TASK)
            .enumerate()
            .for_each(|(i, row)| f(i, row));
    } else {
        data.chunks_mut(row_len)
            .enumerate()
            .for_each(|(i, row)| f(i, row));
    }
}

/// A plane of `rows × row_len` values, each row filled by `fill(row_index, row)`
/// (which must write every element). Sequentially, rows are built in a reused buffer
/// and appended, so the plane is written once; in parallel it is zeroed first.
pub(crate) fn build_rows<T, F>(rows: usize, row_len: usize, parallel: bool, fill: F) -> Vec<T>
where
    T: Copy + Default + Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if parallel {
        let mut out = vec![T::default(); rows * row_len];
        for_each_row(&mut out, row_len, true, fill);
        out
    } else {
        let mut out = Vec::with_capacity(rows * row_len);
        let mut row = vec![T::default(); row_len];
        for y in 0..rows {
            fill(y, &mut row);
            out.extend_from_slice(&row);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_rows_are_the_same_either_way() {
        // Proves both paths of build_rows give the same plane, rows in order.
        let fill = |y: usize, row: &mut [u32]| {
            for (x, v) in row.iter_mut().enumerate() {
                *v = (y * 10 + x) as u32;
            }
        };
        let a = build_rows(6, 3, false, fill);
        let b = build_rows(6, 3, true, fill);
        assert_eq!(a, b);
        assert_eq!(&a[..4], &[0, 1, 2, 10]);
        assert_eq!(a.len(), 18);
    }

    #[test]
    fn every_row_is_visited_once_with_its_index() {
        // Proves both paths hand each row to `f` exactly once, with the right index.
        for parallel in [false, true] {
            let mut data = vec![0usize; 7 * 5];
            for_each_row(&mut data, 5, parallel, |i, row| {
                for v in row.iter_mut() {
                    *v += i + 1;
                }
            });
            for (i, row) in data.chunks(5).enumerate() {
                assert!(row.iter().all(|&v| v == i + 1), "{parallel}");
            }
        }
    }
}
