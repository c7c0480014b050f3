//! One way to turn a third-party reader's panic into an error: [`catch_panic`].
//!
//! Several decoders this pipeline trusts with hostile files panic on some of them instead of
//! returning an error (parquet 60.2 on corrupt pages, burn-optim on an optimiser record without
//! parameter ids, `matfile` and the PyTorch reader on malformed files; all found by the fuzz
//! drivers). Each call site wraps the reader in [`catch_panic`] and turns the message into an
//! error naming its file. While a guarded closure runs, its thread is marked
//! ([`inside_guard`]), so that a process-wide panic hook (the fuzz driver's) can tell a panic
//! that a guard turns into an error from one that escapes.

use std::cell::Cell;
use std::panic::{AssertUnwindSafe, catch_unwind};

thread_local! {
    /// How many [`catch_panic`] calls are running on this thread (they may nest).
    static DEPTH: Cell<u32> = const { Cell::new(0) };
}

/// Runs `f`; a panic inside it becomes `Err` with the panic's message (empty for a payload
/// that is not text). The default panic hook still prints the panic; the process goes on.
///
/// Only for reads whose state is thrown away on error: `f`'s partial work is not unwound
/// further than dropping it (the closure is taken as unwind-safe).
pub fn catch_panic<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    DEPTH.with(|d| d.set(d.get() + 1));
    let result = catch_unwind(AssertUnwindSafe(f));
    DEPTH.with(|d| d.set(d.get() - 1));
    result.map_err(|payload| panic_message(payload.as_ref()).unwrap_or_default())
}

/// Whether the calling thread is inside [`catch_panic`] (read by a panic hook: a panic there
/// will be caught and turned into an error).
pub fn inside_guard() -> bool {
    DEPTH.with(|d| d.get() > 0)
}

/// The text of a panic's payload (`panic!` with a literal or a formatted message; `None` for
/// any other payload), for errors and reports made from caught panics.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> Option<String> {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_its_message_and_the_mark_is_cleared() {
        assert!(!inside_guard());
        assert_eq!(catch_panic(|| 7), Ok(7));
        let n = 3;
        assert_eq!(
            catch_panic(|| -> u8 { panic!("bad page {n}") }),
            Err("bad page 3".to_string())
        );
        assert_eq!(
            catch_panic(|| -> u8 { panic!("literal") }),
            Err("literal".to_string())
        );
        assert_eq!(
            catch_panic(|| -> u8 { std::panic::panic_any(5_u32) }),
            Err(String::new())
        );
        // Nested guards: the mark holds until the outer one ends, also after an inner panic.
        let inner = catch_panic(|| {
            let caught = catch_panic(|| -> u8 { panic!("inner") });
            (caught, inside_guard())
        });
        assert_eq!(inner, Ok((Err("inner".to_string()), true)));
        assert!(!inside_guard());
        // The mark is per thread.
        let other = catch_panic(|| std::thread::spawn(inside_guard).join().unwrap());
        assert_eq!(other, Ok(false));
    }
}
