//! Large working arrays: backed by transparent huge pages where the kernel allows, and filled in
//! parallel.
//!
//! **Why.** A bake's output and the renderer's splat array are hundreds of MB, written once and
//! (the splats) read at random. On 4 KiB pages the first write of each page is a fault (tens of
//! thousands per array, each a zeroed page and a cgroup charge) and every random read is a TLB
//! miss; 2 MiB pages cut both by 512×. The advice changes no contents: where it is refused or
//! unsupported, the arrays behave exactly the same, only slower.

use rayon::prelude::*;

/// Asks the kernel to back the whole 2 MiB-aligned interior of `v`'s allocation (its capacity,
/// not only its length) with transparent huge pages (Linux `madvise(MADV_HUGEPAGE)`; elsewhere
/// nothing happens). Call it before the memory is first written.
pub fn advise_huge_pages<T>(v: &mut Vec<T>) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 1 << 21;
        let start = v.as_mut_ptr() as usize;
        let end = start + v.capacity() * std::mem::size_of::<T>();
        let (a, e) = (start.next_multiple_of(HUGE), end & !(HUGE - 1));
        if e > a {
            // SAFETY: [a, e) lies inside `v`'s own allocation; MADV_HUGEPAGE is advice about
            // how to back those pages and reads or writes no memory.
            unsafe { libc::madvise(a as *mut libc::c_void, e - a, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

/// `n` copies of `value`, on huge pages (see [`advise_huge_pages`]), written in parallel so the
/// first-touch cost is shared by all threads.
pub fn filled<T: Clone + Send + Sync>(n: usize, value: T) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    advise_huge_pages(&mut v);
    v.par_extend(rayon::iter::repeat_n(value, n));
    v
}

#[cfg(test)]
mod tests {
    #[test]
    fn filled_holds_n_copies() {
        let v = super::filled(3_000_001, [1.5f32, -2.0, 0.0]);
        assert_eq!(v.len(), 3_000_001);
        assert!(v.iter().all(|x| *x == [1.5, -2.0, 0.0]));
        assert!(super::filled(0, 7u8).is_empty());
    }
}
