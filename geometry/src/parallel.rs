//! Data-parallel maps over slices on rayon's pool (one pool for the process, work stealing, no
//! thread started per call).

use rayon::prelude::*;

/// Below this many items a map runs on the calling thread.
const MIN_ITEMS_PER_THREAD: usize = 256;

/// Number of threads in the pool (the cores, unless `RAYON_NUM_THREADS` says otherwise).
pub(crate) fn threads() -> usize {
    rayon::current_num_threads()
}

/// `items.iter().map(f).collect()` on the pool; the result is in input order and identical to the
/// sequential one.
pub(crate) fn par_map<T, R, F>(items: &[T], f: F) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync + Send,
{
    if items.len() < 2 * MIN_ITEMS_PER_THREAD {
        return items.iter().map(f).collect();
    }
    items
        .par_iter()
        .with_min_len(MIN_ITEMS_PER_THREAD)
        .map(f)
        .collect()
}

/// Splits `items` into one contiguous chunk per pool thread (at least `min_per_thread` items
/// each) and returns `f(offset of the chunk, chunk)` for each, in order.
pub(crate) fn par_chunks<T, R, F>(items: &[T], min_per_thread: usize, f: F) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(usize, &[T]) -> R + Sync,
{
    let workers = threads().min(items.len() / min_per_thread.max(1)).max(1);
    if workers == 1 {
        return vec![f(0, items)];
    }
    let chunk = items.len().div_ceil(workers);
    items
        .par_chunks(chunk)
        .enumerate()
        .map(|(i, part)| f(i * chunk, part))
        .collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn same_as_sequential() {
        let v: Vec<u64> = (0..10_000).collect();
        let par = super::par_map(&v, |x| x * x + 1);
        let seq: Vec<u64> = v.iter().map(|x| x * x + 1).collect();
        assert_eq!(par, seq);
        assert!(super::par_map(&[] as &[u64], |x| *x).is_empty());
        let offsets = super::par_chunks(&v, 1000, |first, part| (first, part.len()));
        let mut next = 0;
        for (first, len) in offsets {
            assert_eq!(first, next);
            next += len;
        }
        assert_eq!(next, v.len());
    }
}
