//! Which kernels run: the CPU is detected once, at the first layer (or the first
//! [`kernel_path`] call), and every layer then runs the best path it has.
//!
//! | path | needs (x86_64, CPUID and the OS's saved register state) |
//! |------|----------------------------------------------------------|
//! | `avx512vnni` | AVX-512 F + BW + VNNI, AVX2, FMA, F16C |
//! | `avx512` | AVX-512 F + BW, AVX2, FMA, F16C |
//! | `avx2` | AVX2, FMA, F16C |
//! | `portable` | nothing (the only path on other targets, e.g. Cortex-M) |
//!
//! Detection reads CPUID and XGETBV through `core::arch`, so it needs no `std` and works in a
//! `no_std` x86_64 build too; off x86_64 the choice is made at compile time (portable). The
//! decision path reads one cached atomic: no allocation, no lock.
//!
//! Overrides, for tests and benchmarks, can only pick a path the CPU has: with `std`, the
//! environment variable `CAWM_KERNEL_PATH=portable|avx2|avx512|avx512vnni`, read once at
//! detection (an unknown or unavailable value is reported on stderr and the best path used);
//! [`set_kernel_path`] for the whole process; and, with `std`, [`with_kernel_path`] for one
//! closure on the calling thread (what the tests use to run every path side by side).
//!
//! Every path is deterministic; q8 gives the same bits on every path, f32 / f16 differ between
//! paths in the last bits (see `nn::kernel`).

use core::fmt;
use core::sync::atomic::{AtomicU8, Ordering};

/// A set of kernels, best last.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum KernelPath {
    /// Portable Rust (fixed-width lanes the compiler vectorizes; SSE2 `pmaddwd` for q8 on
    /// x86_64, which every x86_64 CPU has).
    Portable,
    /// AVX2 + FMA + F16C: 8 f32 lanes, `vcvtph2ps` for f16, `vpmaddwd` on widened bytes for q8.
    Avx2,
    /// AVX-512 F + BW: 16 f32 lanes, 512-bit `vpmaddwd` for q8.
    Avx512,
    /// AVX-512 with VNNI: as `Avx512`, q8 by `vpdpbusd` (`u8 x i8` in fours).
    Avx512Vnni,
}

impl KernelPath {
    /// Every path, worst first.
    pub const ALL: [KernelPath; 4] = [
        KernelPath::Portable,
        KernelPath::Avx2,
        KernelPath::Avx512,
        KernelPath::Avx512Vnni,
    ];

    /// The name the override and the reports use: `portable`, `avx2`, `avx512`, `avx512vnni`.
    pub const fn name(self) -> &'static str {
        match self {
            KernelPath::Portable => "portable",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
            KernelPath::Avx512Vnni => "avx512vnni",
        }
    }

    /// The path of a [`name`](KernelPath::name), if it is one.
    pub fn from_name(name: &str) -> Option<KernelPath> {
        KernelPath::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether this CPU (and its OS) can run the path.
    pub fn is_available(self) -> bool {
        self <= best_kernel_path()
    }

    const fn code(self) -> u8 {
        self as u8 + 1
    }

    const fn from_code(code: u8) -> Option<KernelPath> {
        match code {
            1 => Some(KernelPath::Portable),
            2 => Some(KernelPath::Avx2),
            3 => Some(KernelPath::Avx512),
            4 => Some(KernelPath::Avx512Vnni),
            _ => None,
        }
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// [`set_kernel_path`] or [`with_kernel_path`] asked for a path this CPU cannot run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelPathUnavailable {
    /// The path asked for.
    pub requested: KernelPath,
    /// The best path this CPU has.
    pub best: KernelPath,
}

impl fmt::Display for KernelPathUnavailable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "kernel path `{}` is not available on this CPU (the best it has is `{}`)",
            self.requested, self.best
        )
    }
}

impl core::error::Error for KernelPathUnavailable {}

/// The best path the CPU has (0: not detected yet).
static BEST: AtomicU8 = AtomicU8::new(0);
/// The path in use (0: not chosen yet).
static CHOSEN: AtomicU8 = AtomicU8::new(0);

/// The best path this CPU has, detected once.
pub fn best_kernel_path() -> KernelPath {
    if let Some(p) = KernelPath::from_code(BEST.load(Ordering::Relaxed)) {
        return p;
    }
    let p = detect();
    BEST.store(p.code(), Ordering::Relaxed);
    p
}

/// The path the layers run now: this thread's [`with_kernel_path`] if inside one, else the
/// process's (the best the CPU has, unless `CAWM_KERNEL_PATH` or [`set_kernel_path`] chose
/// another).
#[inline]
pub fn kernel_path() -> KernelPath {
    #[cfg(feature = "std")]
    if let Some(p) = KernelPath::from_code(THREAD.with(|t| t.get())) {
        return p;
    }
    match KernelPath::from_code(CHOSEN.load(Ordering::Relaxed)) {
        Some(p) => p,
        None => choose(),
    }
}

/// First use: the best path, or the environment's override where it names one the CPU has.
#[cold]
fn choose() -> KernelPath {
    let best = best_kernel_path();
    #[allow(unused_mut)]
    let mut p = best;
    #[cfg(feature = "std")]
    if let Ok(name) = std::env::var("CAWM_KERNEL_PATH") {
        match KernelPath::from_name(name.trim()) {
            Some(want) if want <= best => p = want,
            Some(want) => std::eprintln!(
                "cawm-core: CAWM_KERNEL_PATH={name}: {}; using `{best}`",
                KernelPathUnavailable {
                    requested: want,
                    best
                }
            ),
            None => std::eprintln!(
                "cawm-core: CAWM_KERNEL_PATH={name} is not a kernel path (portable, avx2, \
                 avx512, avx512vnni); using `{best}`"
            ),
        }
    }
    // A concurrent first use computes the same value; a `set_kernel_path` in between wins.
    match CHOSEN.compare_exchange(0, p.code(), Ordering::Relaxed, Ordering::Relaxed) {
        Ok(_) => p,
        Err(other) => KernelPath::from_code(other).unwrap_or(p),
    }
}

/// Run every later decision of the process on `path` (tests, benchmarks); refused when the CPU
/// lacks it. Decisions already running on another thread may finish a layer on the old path.
pub fn set_kernel_path(path: KernelPath) -> Result<(), KernelPathUnavailable> {
    let best = best_kernel_path();
    if path > best {
        return Err(KernelPathUnavailable {
            requested: path,
            best,
        });
    }
    CHOSEN.store(path.code(), Ordering::Relaxed);
    Ok(())
}

#[cfg(feature = "std")]
std::thread_local! {
    /// This thread's override (0: none).
    static THREAD: core::cell::Cell<u8> = const { core::cell::Cell::new(0) };
}

/// Run `f` with this thread's layers on `path` (the process's path for other threads is
/// unchanged; the previous override of this thread comes back after `f`, also on a panic);
/// refused when the CPU lacks `path`.
#[cfg(feature = "std")]
pub fn with_kernel_path<R>(
    path: KernelPath,
    f: impl FnOnce() -> R,
) -> Result<R, KernelPathUnavailable> {
    let best = best_kernel_path();
    if path > best {
        return Err(KernelPathUnavailable {
            requested: path,
            best,
        });
    }
    struct Restore(u8);
    impl Drop for Restore {
        fn drop(&mut self) {
            THREAD.with(|t| t.set(self.0));
        }
    }
    let _restore = Restore(THREAD.with(|t| t.replace(path.code())));
    Ok(f())
}

/// The best path of this CPU, from CPUID and XGETBV (the OS must save the wide registers).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
fn detect() -> KernelPath {
    use core::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
    let bit = |reg: u32, b: u32| (reg >> b) & 1 == 1;
    // Leaf 7 is read only when leaf 0 reports it.
    let l1 = __cpuid(1);
    if __cpuid(0).eax < 7 {
        return KernelPath::Portable;
    }
    let l7 = __cpuid_count(7, 0);
    // CPUID.1:ECX.OSXSAVE says XGETBV is usable.
    if !bit(l1.ecx, 27) {
        return KernelPath::Portable;
    }
    // SAFETY: OSXSAVE is set, so XGETBV(0) is defined on this CPU.
    let xcr0 = unsafe { _xgetbv(0) };
    let os_avx = xcr0 & 0x6 == 0x6; // SSE and AVX state
    let os_avx512 = xcr0 & 0xe6 == 0xe6; // and opmask, ZMM_Hi256, Hi16_ZMM
    let (fma, avx, f16c) = (bit(l1.ecx, 12), bit(l1.ecx, 28), bit(l1.ecx, 29));
    let avx2 = bit(l7.ebx, 5);
    let (avx512f, avx512bw) = (bit(l7.ebx, 16), bit(l7.ebx, 30));
    let vnni = bit(l7.ecx, 11);
    if !(os_avx && avx && avx2 && fma && f16c) {
        return KernelPath::Portable;
    }
    if !(os_avx512 && avx512f && avx512bw) {
        return KernelPath::Avx2;
    }
    if vnni {
        KernelPath::Avx512Vnni
    } else {
        KernelPath::Avx512
    }
}

/// Off x86_64: the portable kernels, chosen at compile time.
#[cfg(not(target_arch = "x86_64"))]
fn detect() -> KernelPath {
    KernelPath::Portable
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[cfg(feature = "std")]
    #[test]
    fn overrides_refuse_what_the_cpu_lacks_and_names_round_trip() {
        let best = best_kernel_path();
        std::eprintln!("kernel path: this CPU's best is `{best}`");
        for p in KernelPath::ALL {
            assert_eq!(KernelPath::from_name(p.name()), Some(p));
            assert_eq!(std::format!("{p}"), p.name());
            let r = with_kernel_path(p, kernel_path);
            if p <= best {
                assert_eq!(r, Ok(p));
            } else {
                assert_eq!(r, Err(KernelPathUnavailable { requested: p, best }));
            }
        }
        assert_eq!(KernelPath::from_name("sse9"), None);
        // Nested overrides restore the outer one.
        let inner = with_kernel_path(KernelPath::Portable, || {
            let _ = with_kernel_path(best, kernel_path);
            kernel_path()
        });
        assert_eq!(inner, Ok(KernelPath::Portable));
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn detection_agrees_with_std() {
        let std_avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("f16c");
        let std_avx512 = std_avx2
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw");
        let std_vnni = std_avx512 && std::arch::is_x86_feature_detected!("avx512vnni");
        let want = if std_vnni {
            KernelPath::Avx512Vnni
        } else if std_avx512 {
            KernelPath::Avx512
        } else if std_avx2 {
            KernelPath::Avx2
        } else {
            KernelPath::Portable
        };
        assert_eq!(detect(), want);
    }
}
