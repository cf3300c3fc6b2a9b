//! Spreading one epoch's per-rover work over the cores: the items (rover
//! slots) are taken in chunks from one shared counter by the calling thread
//! and by `threads − 1` scoped helper threads, so a slow item or a busy core
//! never leaves the others idle, and the call returns when every item is
//! done. Each thread keeps its own accumulator (counters, samples) so the
//! hot loop touches no shared cache line but the counter; the caller merges
//! them.
//!
//! A short list (one chunk or less) runs on the calling thread alone: no
//! thread is started for it.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// The threads an epoch's work is spread over: the cores available (at
/// least 1, at most 8), read once (the standard library reads the
/// affinity mask and the cgroup quota files on every call).
pub fn default_threads() -> usize {
    static THREADS: OnceLock<usize> = OnceLock::new();
    *THREADS.get_or_init(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, 8)
    })
}

/// Runs `f` on every item, spread over up to `threads` threads in chunks
/// of `chunk` items; returns the accumulators, one per thread that ran.
pub fn for_each<T, A, F>(items: &[T], threads: usize, chunk: usize, f: F) -> Vec<A>
where
    T: Sync,
    A: Default + Send,
    F: Fn(&T, &mut A) + Sync,
{
    let chunk = chunk.max(1);
    let threads = threads.clamp(1, items.len().div_ceil(chunk).max(1));
    let next = AtomicUsize::new(0);
    let work = |acc: &mut A| loop {
        let start = next.fetch_add(chunk, Ordering::Relaxed);
        if start >= items.len() {
            break;
        }
        for item in &items[start..(start + chunk).min(items.len())] {
            f(item, acc);
        }
    };
    if threads == 1 {
        let mut acc = A::default();
        work(&mut acc);
        return vec![acc];
    }
    std::thread::scope(|s| {
        let helpers: Vec<_> = (1..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut acc = A::default();
                    work(&mut acc);
                    acc
                })
            })
            .collect();
        let mut own = A::default();
        work(&mut own);
        let mut out = vec![own];
        // A helper that panicked did part of the work; what it had counted
        // is lost, the items it left are taken by the others.
        out.extend(helpers.into_iter().filter_map(|h| h.join().ok()));
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;
    use std::sync::Mutex;

    #[test]
    fn every_item_is_done_once_over_several_threads() {
        let items: Vec<u32> = (0..10_007).collect();
        let seen = Mutex::new(Vec::new());
        let accs = for_each(&items, 3, 64, |x, acc: &mut (u64, u32)| {
            acc.0 += u64::from(*x);
            acc.1 += 1;
            if let Ok(mut s) = seen.lock() {
                s.push(*x);
            }
        });
        let sum: u64 = accs.iter().map(|a| a.0).sum();
        let count: u32 = accs.iter().map(|a| a.1).sum();
        assert_eq!(count, 10_007);
        assert_eq!(sum, (0..10_007u64).sum::<u64>());
        let seen = seen.into_inner().expect("not poisoned");
        assert_eq!(seen.len(), 10_007);
        assert_eq!(seen.iter().collect::<BTreeSet<_>>().len(), 10_007);
        assert!(accs.len() <= 3);
    }

    #[test]
    fn short_lists_and_empty_lists_run_on_the_caller() {
        let caller = std::thread::current().id();
        let accs = for_each(
            &[1, 2, 3],
            4,
            64,
            |_, acc: &mut Vec<std::thread::ThreadId>| acc.push(std::thread::current().id()),
        );
        assert_eq!(accs.len(), 1);
        assert!(accs[0].iter().all(|t| *t == caller));
        let none: Vec<u8> = Vec::new();
        let accs = for_each(&none, 4, 64, |_, acc: &mut u32| *acc += 1);
        assert_eq!(accs.iter().sum::<u32>(), 0);
    }
}
