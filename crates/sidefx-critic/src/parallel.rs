//! Work spread over the cores in a fixed partition: results come back in
//! task order and each task computes the same thing whichever thread runs
//! it, so the bytes do not depend on the thread count.

/// `requested` threads, or every core for 0.
pub fn threads(requested: usize) -> usize {
    match requested {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
}

/// `f(0..tasks)` on up to `threads` threads (contiguous blocks of tasks per
/// thread), in task order.
pub fn map_ordered<T: Send>(
    tasks: usize,
    threads: usize,
    f: &(dyn Fn(usize) -> T + Sync),
) -> Vec<T> {
    let threads = threads.clamp(1, tasks.max(1));
    if threads == 1 {
        return (0..tasks).map(f).collect();
    }
    let block = |j: usize| j * tasks / threads..(j + 1) * tasks / threads;
    std::thread::scope(|s| {
        let handles: Vec<_> = (1..threads)
            .map(|j| s.spawn(move || block(j).map(f).collect::<Vec<T>>()))
            .collect();
        let mut out: Vec<T> = block(0).map(f).collect();
        for h in handles {
            out.extend(h.join().expect("a worker thread panicked"));
        }
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_keep_task_order_at_any_thread_count() {
        let one = map_ordered(7, 1, &|i| i * i);
        for t in [2, 3, 8] {
            assert_eq!(map_ordered(7, t, &|i| i * i), one, "{t} threads");
        }
        assert_eq!(one, vec![0, 1, 4, 9, 16, 25, 36]);
        assert!(map_ordered(0, 2, &|i| i).is_empty());
    }
}
