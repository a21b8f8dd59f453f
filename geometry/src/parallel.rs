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
    let workers = threads().min(items.len() / MIN_ITEMS_PER_THREAD).max(1);
    if workers == 1 {
        return items.iter().map(f).collect();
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
                    .spawn_scoped(scope, move || part.iter().map(f).collect::<Vec<R>>())
            })
            .collect();
        let mut out = Vec::with_capacity(items.len());
        for (handle, part) in handles.into_iter().zip(items.chunks(chunk)) {
            match handle.map(|h| h.join()) {
                Ok(Ok(mut v)) => out.append(&mut v),
                Ok(Err(panic)) => std::panic::resume_unwind(panic),
                // The thread could not be started: do its share here.
                Err(_) => out.extend(part.iter().map(f)),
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
    }
}
