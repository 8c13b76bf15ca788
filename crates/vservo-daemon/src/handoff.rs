//! Lock-free "newest value wins" handoff between threads.
//!
//! A [`Mailbox`] holds at most one value. The producer overwrites whatever is there
//! ([`Mailbox::publish`], never blocks, never allocates: `crossbeam_queue::ArrayQueue` with
//! capacity 1 and `force_push`); the consumer takes the newest value if there is one
//! ([`Mailbox::take`], never blocks) and keeps it for as long as it needs it. A value that was
//! overwritten before being taken is counted ([`Mailbox::overwritten`]), which is how skipped
//! camera frames show up. A consumer that sleeps between values registers its thread
//! ([`Mailbox::set_consumer`]); each publish then unparks it, so it can wait with
//! `std::thread::park_timeout` and act on a value as soon as it is there.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use crossbeam_queue::ArrayQueue;

/// A single-slot, lock-free, overwrite-on-publish mailbox.
#[derive(Debug)]
pub struct Mailbox<T> {
    slot: ArrayQueue<T>,
    published: AtomicU64,
    overwritten: AtomicU64,
    consumer: OnceLock<std::thread::Thread>,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T> Mailbox<T> {
    /// An empty mailbox.
    #[must_use]
    pub fn new() -> Self {
        Self {
            slot: ArrayQueue::new(1),
            published: AtomicU64::new(0),
            overwritten: AtomicU64::new(0),
            consumer: OnceLock::new(),
        }
    }

    /// Registers the thread to unpark on each publish. The first registration stays: false
    /// when another thread was registered before.
    pub fn set_consumer(&self, thread: std::thread::Thread) -> bool {
        self.consumer.set(thread).is_ok()
    }

    /// Puts `value` in the mailbox, replacing (and returning) an untaken older one, and
    /// unparks the consumer.
    pub fn publish(&self, value: T) -> Option<T> {
        self.published.fetch_add(1, Ordering::Relaxed);
        let old = self.slot.force_push(value);
        if old.is_some() {
            self.overwritten.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(t) = self.consumer.get() {
            t.unpark();
        }
        old
    }

    /// Takes the newest value, if one was published since the last take.
    pub fn take(&self) -> Option<T> {
        self.slot.pop()
    }

    /// Whether a value waits to be taken.
    pub fn is_full(&self) -> bool {
        self.slot.is_full()
    }

    /// Values published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Ordering::Relaxed)
    }

    /// Values replaced before the consumer took them.
    pub fn overwritten(&self) -> u64 {
        self.overwritten.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    #[test]
    fn consumer_sees_the_newest_and_overwrites_are_counted() {
        let m = Mailbox::new();
        assert!(m.take().is_none());
        m.publish(1);
        m.publish(2);
        m.publish(3);
        assert_eq!(m.take(), Some(3));
        assert_eq!(m.take(), None);
        assert_eq!((m.published(), m.overwritten()), (3, 2));
    }

    #[test]
    fn concurrent_values_arrive_in_order_and_the_last_is_never_lost() {
        let m = Arc::new(Mailbox::new());
        let p = m.clone();
        let producer = std::thread::spawn(move || {
            for i in 1..=100_000u64 {
                p.publish(i);
            }
        });
        let mut last = 0;
        loop {
            if let Some(v) = m.take() {
                assert!(v > last, "{v} after {last}");
                last = v;
                if v == 100_000 {
                    break;
                }
            }
        }
        producer.join().unwrap();
    }
}
