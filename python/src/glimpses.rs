//! Where a slot's glimpses are cut from: the task set's scenes (the core's `foveate`, row by
//! row), or the same scenes cut once into the core's column [`Strips`], so that each glimpse is
//! one contiguous copy. The strips are what makes the vector environment fast when its scenes
//! do not fit in the cache (docs/python.md, "Speed"); the bytes are the same either way (a core
//! test and `test_vector.py` check it).

use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, Observation, STRIPS_LEN, Strips, TaskId, foveate};

use crate::tasks::task_parts;

/// Transparent huge pages are 2 MB: the strips start on that boundary so that the kernel can
/// back them with huge pages, which takes the TLB misses out of the copies.
const HUGE_PAGE: usize = 1 << 21;

/// The most memory `strips=None` (the default) spends on strips: 1 GiB, 150 scenes; a larger
/// manifest crops its scenes unless `strips=True` asks for them.
pub(crate) const AUTO_MAX_BYTES: usize = 1 << 30;

/// The strips of the tasks an environment draws from, in one buffer.
pub(crate) struct Cut {
    buf: Vec<u8>,
    /// Offset of the first strip byte in `buf` (the huge-page boundary).
    start: usize,
    /// Block of each task in the buffer; `None` for tasks the environment never draws.
    block: Vec<Option<usize>>,
}

impl Cut {
    /// Bytes the strips of `active` take.
    pub(crate) fn len_for(set: &TaskSet, active: &[TaskId]) -> usize {
        blocks(set, active).1 * STRIPS_LEN
    }

    /// Cut the scenes of `active` (each once) into strips.
    pub(crate) fn new(set: &TaskSet, active: &[TaskId]) -> Result<Cut, String> {
        let (block, n) = blocks(set, active);
        let len = n * STRIPS_LEN;
        // Zeroed memory comes untouched from the kernel, so the advice below applies before
        // the first write places the pages.
        let mut buf = vec![0u8; len + HUGE_PAGE];
        let start = buf.as_ptr().align_offset(HUGE_PAGE).min(HUGE_PAGE);
        advise_huge_pages(&mut buf[start..start + len]);
        let mut cut = Cut { buf, start, block };
        for (t, b) in cut.block.iter().enumerate() {
            if let Some(b) = *b {
                let at = cut.start + b * STRIPS_LEN;
                Strips::cut(
                    &task_parts(set, t as TaskId).0,
                    &mut cut.buf[at..at + STRIPS_LEN],
                )
                .map_err(|e| format!("cutting task {t} into strips: {e}"))?;
            }
        }
        Ok(cut)
    }

    /// Task `t`'s strips; `None` for a task the environment never draws.
    pub(crate) fn strips(&self, t: TaskId) -> Option<Strips<'_>> {
        let b = (*self.block.get(t as usize)?)?;
        let at = self.start + b * STRIPS_LEN;
        Strips::new(&self.buf[at..at + STRIPS_LEN]).ok()
    }
}

/// Each task's block in the strip buffer (`None`: not drawn), and the number of blocks.
fn blocks(set: &TaskSet, active: &[TaskId]) -> (Vec<Option<usize>>, usize) {
    let mut block = vec![None; set.len()];
    let mut n = 0;
    for &t in active {
        if let Some(b @ None) = block.get_mut(t as usize) {
            *b = Some(n);
            n += 1;
        }
    }
    (block, n)
}

/// Ask Linux to back `bytes` with transparent huge pages (a hint: it may refuse, and nothing
/// but speed depends on it).
fn advise_huge_pages(bytes: &mut [u8]) {
    #[cfg(target_os = "linux")]
    // SAFETY: madvise only changes how the kernel backs these pages, which this buffer owns;
    // the range starts on a page boundary (a huge-page one) as madvise requires.
    unsafe {
        libc::madvise(bytes.as_mut_ptr().cast(), bytes.len(), libc::MADV_HUGEPAGE);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = bytes;
}

/// A task set and, if the environment cut them, its strips.
#[derive(Clone, Copy)]
pub(crate) struct Glimpses<'a> {
    pub(crate) set: &'a TaskSet,
    pub(crate) cut: Option<&'a Cut>,
}

impl<'a> Glimpses<'a> {
    /// Glimpses straight from the scenes.
    pub(crate) fn scenes(set: &'a TaskSet) -> Glimpses<'a> {
        Glimpses { set, cut: None }
    }

    /// Write task `t`'s glimpse at `cell` into `obs`.
    pub(crate) fn foveate(&self, t: TaskId, cell: Cell, obs: &mut Observation) {
        match self.cut.and_then(|c| c.strips(t)) {
            Some(strips) => strips.foveate(cell, obs),
            None => foveate(&task_parts(self.set, t).0, cell, obs),
        }
    }
}
