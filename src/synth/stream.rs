//! A synthetic event stream of a moving body: each pixel whose body-mask state changes between
//! two consecutive masks fires one event (ON when it becomes body, OFF when it becomes
//! background) at a time drawn uniformly between the two masks, over uniform background
//! noise. Used by the demo to drive `hmdkit run`; the masks come from `hmdkit gt`.

use rand::{Rng, SeedableRng};

use crate::events::Event;
use crate::imageio::GrayImage;

/// The events between consecutive `(t_us, mask)` pairs (masks of equal size, body > 127),
/// plus `noise_hz` background events per second over the whole sensor. Time-ordered.
pub fn events_from_masks(masks: &[(i64, GrayImage)], noise_hz: f64, seed: u64) -> Vec<Event> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for pair in masks.windows(2) {
        let ((t0, a), (t1, b)) = (&pair[0], &pair[1]);
        if a.width != b.width || a.height != b.height || t1 <= t0 {
            continue;
        }
        let w = a.width as usize;
        for (i, (pa, pb)) in a.data.iter().zip(&b.data).enumerate() {
            let (was, is) = (*pa > 127, *pb > 127);
            if was != is {
                out.push(Event {
                    t_us: rng.random_range(*t0..*t1),
                    x: (i % w) as i16,
                    y: (i / w) as i16,
                    on: is,
                });
            }
        }
        let noise = (noise_hz * (t1 - t0) as f64 * 1e-6).round() as usize;
        for _ in 0..noise {
            out.push(Event {
                t_us: rng.random_range(*t0..*t1),
                x: rng.random_range(0..a.width) as i16,
                y: rng.random_range(0..a.height) as i16,
                on: rng.random_bool(0.5),
            });
        }
    }
    out.sort_by_key(|e| e.t_us);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flips_fire_one_event_each_with_the_right_polarity() {
        let mask = |on: &[usize]| {
            let mut data = vec![0u8; 12];
            on.iter().for_each(|i| data[*i] = 255);
            GrayImage {
                width: 4,
                height: 3,
                data,
            }
        };
        let masks = [
            (0, mask(&[0, 1])),
            (1000, mask(&[1, 5])),
            (2000, mask(&[1, 5])),
        ];
        let ev = events_from_masks(&masks, 0.0, 1);
        assert_eq!(ev.len(), 2);
        let off = ev.iter().find(|e| !e.on).unwrap();
        let on = ev.iter().find(|e| e.on).unwrap();
        assert_eq!((off.x, off.y), (0, 0));
        assert_eq!((on.x, on.y), (1, 1));
        assert!(ev.iter().all(|e| (0..1000).contains(&e.t_us)));
        assert_eq!(events_from_masks(&masks, 5000.0, 1).len(), 2 + 5 + 5);
    }
}
