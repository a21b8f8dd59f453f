//! A minimal data-parallel map over slices with scoped standard threads (no thread pool).

use std::num::NonZeroUsize;

/// Below this many items a map runs on the calling thread.
const MIN_ITEMS_PER_THREAD: usize = 256;

/// Number of worker threads to use.
pub(crate) fn threads() -> usize {
    std::thread::available_parallelism()
        .map(NonZeroUsize::get)
        .unwrap_or(1)
}

/// `items.iter().map(f).collect()`, split into contiguous chunks over all cores; the result is
/// in input order and identical to the sequential one.
pub(crate) fn par_map<T, R, F>(items: &[T], f: F) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(&T) -> R + Sync,
{
    let parts = par_chunks(items, MIN_ITEMS_PER_THREAD, |_, part| {
        part.iter().map(&f).collect::<Vec<R>>()
    });
    let mut out = Vec::with_capacity(items.len());
    for mut part in parts {
        out.append(&mut part);
    }
    out
}

/// Splits `items` into one contiguous chunk per core (at least `min_per_thread` items each)
/// and returns `f(offset of the chunk, chunk)` for each, in order.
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
    let f = &f;
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .enumerate()
            .map(|(i, part)| {
                std::thread::Builder::new()
                    .name(format!("geometry-par-{i}"))
                    .spawn_scoped(scope, move || f(i * chunk, part))
            })
            .collect();
        let mut out = Vec::with_capacity(workers);
        for (i, (handle, part)) in handles.into_iter().zip(items.chunks(chunk)).enumerate() {
            match handle.map(|h| h.join()) {
                Ok(Ok(r)) => out.push(r),
                Ok(Err(panic)) => std::panic::resume_unwind(panic),
                // The thread could not be started: do its share here.
                Err(_) => out.push(f(i * chunk, part)),
            }
        }
        out
    })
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
