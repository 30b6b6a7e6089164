//! The observations of one Session stream that wait behind its running
//! step. When the queue is full the oldest waiting observation gives way to
//! the newcomer: a controller wants its freshest state answered, and the
//! edge drops action steps that come back late anyway.
//!
//! Written here because neither of tokio's channels does this: the bounded
//! mpsc refuses the newcomer, and broadcast drops the oldest without handing
//! it back, where the gateway must answer each displaced observation with a
//! StepError so that none is lost without a word.

use std::collections::VecDeque;
use std::sync::Mutex;

use tokio::sync::Notify;

pub struct SessionQueue<T> {
    state: Mutex<State<T>>,
    ready: Notify,
    capacity: usize,
}

struct State<T> {
    waiting: VecDeque<T>,
    closed: bool,
}

impl<T> SessionQueue<T> {
    /// A queue holding at most `capacity` items (at least one).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            state: Mutex::new(State {
                waiting: VecDeque::with_capacity(capacity),
                closed: false,
            }),
            ready: Notify::new(),
            capacity,
        }
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State<T>> {
        // The lock is held for a push or pop only, which cannot panic
        // midway; a poisoned lock still holds a consistent queue.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Queues `item` behind the others; when the queue was full, returns
    /// the oldest waiting item, which it displaced.
    pub fn push(&self, item: T) -> Option<T> {
        let displaced = {
            let mut state = self.state();
            let displaced = if state.waiting.len() >= self.capacity {
                state.waiting.pop_front()
            } else {
                None
            };
            state.waiting.push_back(item);
            displaced
        };
        self.ready.notify_one();
        displaced
    }

    /// No more pushes come: `pop` hands out what is left, then `None`.
    pub fn close(&self) {
        self.state().closed = true;
        self.ready.notify_one();
    }

    /// The oldest waiting item, waiting for one to come; `None` once the
    /// queue is closed and empty.
    pub async fn pop(&self) -> Option<T> {
        loop {
            {
                let mut state = self.state();
                if let Some(item) = state.waiting.pop_front() {
                    return Some(item);
                }
                if state.closed {
                    return None;
                }
            }
            // A push between the check above and this wait leaves a permit,
            // so the wait returns at once.
            self.ready.notified().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use super::*;

    #[tokio::test]
    async fn a_full_queue_gives_up_its_oldest_item() {
        let queue = SessionQueue::new(2);
        assert_eq!(queue.push(1), None);
        assert_eq!(queue.push(2), None);
        assert_eq!(queue.push(3), Some(1));
        assert_eq!(queue.push(4), Some(2));
        assert_eq!(queue.pop().await, Some(3));
        assert_eq!(queue.pop().await, Some(4));
    }

    #[tokio::test]
    async fn a_zero_capacity_still_holds_the_newest() {
        let queue = SessionQueue::new(0);
        assert_eq!(queue.push("a"), None);
        assert_eq!(queue.push("b"), Some("a"));
        assert_eq!(queue.pop().await, Some("b"));
    }

    #[tokio::test]
    async fn a_closed_queue_hands_out_what_is_left_then_ends() {
        let queue = SessionQueue::new(3);
        queue.push(1);
        queue.push(2);
        queue.close();
        assert_eq!(queue.pop().await, Some(1));
        assert_eq!(queue.pop().await, Some(2));
        assert_eq!(queue.pop().await, None);
    }

    #[tokio::test]
    async fn a_waiting_pop_wakes_for_a_push_and_for_close() {
        let queue = Arc::new(SessionQueue::new(1));
        let waiter = tokio::spawn({
            let queue = Arc::clone(&queue);
            async move { (queue.pop().await, queue.pop().await) }
        });
        tokio::time::sleep(Duration::from_millis(20)).await;
        queue.push(7);
        tokio::time::sleep(Duration::from_millis(20)).await;
        queue.close();
        let popped = tokio::time::timeout(Duration::from_secs(5), waiter)
            .await
            .expect("pop wakes up")
            .expect("the waiter does not panic");
        assert_eq!(popped, (Some(7), None));
    }
}
