//! Counted, not guessed: every queue submission, every byte uploaded (buffer creation with contents,
//! `write_buffer`, uniform blocks) and every readback goes through [`GpuContext`](super::GpuContext) methods that count it here.
//! Stage code reads a [`GpuCounters`] snapshot before and after its work; the difference is what it cost.

use std::sync::atomic::{AtomicU64, Ordering};

/// Running totals of one context (atomics: the context is shared between threads).
#[derive(Default, Debug)]
pub(crate) struct TransferCounters {
    submissions: AtomicU64,
    uploaded_bytes: AtomicU64,
    readbacks: AtomicU64,
    readback_bytes: AtomicU64,
}

/// A snapshot of a context's transfer totals, or the difference of two snapshots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GpuCounters {
    /// `queue.submit` calls.
    pub submissions: u64,
    /// Bytes copied from the host to the device.
    pub uploaded_bytes: u64,
    /// Buffer maps that waited for the device (each one a host round trip).
    pub readbacks: u64,
    /// Bytes copied from the device to the host.
    pub readback_bytes: u64,
}

impl GpuCounters {
    /// `self − earlier`, saturating (another thread's work between the snapshots is included: snapshots of a
    /// shared context bound, not measure, one caller's traffic).
    pub fn since(&self, earlier: &GpuCounters) -> GpuCounters {
        GpuCounters {
            submissions: self.submissions.saturating_sub(earlier.submissions),
            uploaded_bytes: self.uploaded_bytes.saturating_sub(earlier.uploaded_bytes),
            readbacks: self.readbacks.saturating_sub(earlier.readbacks),
            readback_bytes: self.readback_bytes.saturating_sub(earlier.readback_bytes),
        }
    }

    /// Sums another count into this one.
    pub fn accumulate(&mut self, o: &GpuCounters) {
        self.submissions += o.submissions;
        self.uploaded_bytes += o.uploaded_bytes;
        self.readbacks += o.readbacks;
        self.readback_bytes += o.readback_bytes;
    }
}

impl TransferCounters {
    pub(crate) fn submitted(&self) {
        self.submissions.fetch_add(1, Ordering::Relaxed);
    }

    pub(crate) fn uploaded(&self, bytes: u64) {
        self.uploaded_bytes.fetch_add(bytes, Ordering::Relaxed);
    }

    pub(crate) fn read_back(&self, bytes: u64) {
        self.readbacks.fetch_add(1, Ordering::Relaxed);
        self.readback_bytes.fetch_add(bytes, Ordering::Relaxed);
    }

    pub(crate) fn snapshot(&self) -> GpuCounters {
        GpuCounters {
            submissions: self.submissions.load(Ordering::Relaxed),
            uploaded_bytes: self.uploaded_bytes.load(Ordering::Relaxed),
            readbacks: self.readbacks.load(Ordering::Relaxed),
            readback_bytes: self.readback_bytes.load(Ordering::Relaxed),
        }
    }
}
