//! The pedestrian filter (SPEC section 5.10): where the parameters declare the noise of
//! perception's pedestrian positions or velocities, each track is estimated from every
//! frame seen of it, not from the last one alone, by a Kalman filter on its lateral
//! position and velocity. A single noisy velocity sample then no longer turns a
//! chosen escape into another, nor a waiting pedestrian into a walking one.
//!
//! With neither noise declared the filter is not run and the law sees each frame as it
//! came, bit for bit.

use super::geometry::{PedestrianTrack, MAX_LATERAL_POSITION_M, MAX_PEDESTRIAN_SPEED_MPS};
use super::tracks::MAX_PEDESTRIANS;

/// How fast a pedestrian's lateral velocity may change between frames, as the standard
/// deviation of a constant acceleration over each interval, m/s^2. A walker stepping
/// off reaches walking speed in a few tenths of a second; a runner breaks into a run in
/// about as long.
pub const PEDESTRIAN_ACCEL_SIGMA_MPS2: f64 = 10.0;
/// A pedestrian not seen for longer than this starts afresh from her next frame, ns:
/// what the filter knew of her walk is too old to weigh against it.
pub const FORGET_AFTER_NS: u64 = 1_000_000_000;
/// The smallest noise the filter assumes for a measurement declared exact: it keeps the
/// update's matrix invertible, and its weight on that measurement all but whole.
const EXACT_SIGMA: f64 = 1e-4;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Estimate {
    id: u64,
    stamp_ns: u64,
    position_m: f64,
    velocity_mps: f64,
    /// The covariance of (position, velocity): `[p_yy, p_yv, p_vv]`.
    covariance: [f64; 3],
}

/// One estimate per pedestrian seen lately, in a fixed array.
#[derive(Debug, Clone, Default)]
pub struct PedestrianFilter {
    slots: [Option<Estimate>; MAX_PEDESTRIANS],
}

/// The declared measurement noise, standard deviations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    pub position_sigma_m: f64,
    pub velocity_sigma_mps: f64,
}

impl Noise {
    /// Whether there is anything to filter.
    pub fn declared(&self) -> bool {
        self.position_sigma_m > 0.0 || self.velocity_sigma_mps > 0.0
    }
}

impl PedestrianFilter {
    /// Estimates each track of `seen` at `now_ns` into `out`, forgetting estimates last
    /// updated more than [`FORGET_AFTER_NS`] ago, or after `now_ns` (a clock that went
    /// backwards). Returns how many it wrote (`seen.len()`).
    pub fn update(
        &mut self,
        seen: &[PedestrianTrack],
        now_ns: u64,
        noise: Noise,
        out: &mut [PedestrianTrack; MAX_PEDESTRIANS],
    ) -> usize {
        for slot in self.slots.iter_mut() {
            let stale = |e: Estimate| now_ns < e.stamp_ns || now_ns - e.stamp_ns > FORGET_AFTER_NS;
            if slot.is_some_and(stale) {
                *slot = None;
            }
        }
        let r_yy = noise.position_sigma_m.max(EXACT_SIGMA).powi(2);
        let r_vv = noise.velocity_sigma_mps.max(EXACT_SIGMA).powi(2);
        for (track, estimated) in seen.iter().zip(out.iter_mut()) {
            let found = self
                .slots
                .iter()
                .position(|slot| slot.is_some_and(|e| e.id == track.id));
            let next = match found.and_then(|i| self.slots[i]) {
                Some(previous) => filtered(previous, track, now_ns, r_yy, r_vv),
                None => Estimate {
                    id: track.id,
                    stamp_ns: now_ns,
                    position_m: track.lateral_position_m,
                    velocity_mps: track.lateral_velocity_mps,
                    covariance: [r_yy, 0.0, r_vv],
                },
            };
            let index = found
                .or_else(|| self.slots.iter().position(Option::is_none))
                .or_else(|| {
                    self.slots
                        .iter()
                        .enumerate()
                        .min_by_key(|(_, slot)| slot.map_or(0, |e| e.stamp_ns))
                        .map(|(i, _)| i)
                });
            if let Some(i) = index {
                self.slots[i] = Some(next);
            }
            *estimated = PedestrianTrack {
                id: track.id,
                // A measurement declared exact is taken as it came: the filter's
                // estimate of it is within EXACT_SIGMA, and a pedestrian standing on a
                // zone's edge would be in it on one frame and out on the next. A
                // weighted mean of values in range stays in range; the clamp only
                // guards the rounding at the bounds.
                lateral_position_m: if noise.position_sigma_m > 0.0 {
                    next.position_m
                        .clamp(-MAX_LATERAL_POSITION_M, MAX_LATERAL_POSITION_M)
                } else {
                    track.lateral_position_m
                },
                lateral_velocity_mps: if noise.velocity_sigma_mps > 0.0 {
                    next.velocity_mps
                        .clamp(-MAX_PEDESTRIAN_SPEED_MPS, MAX_PEDESTRIAN_SPEED_MPS)
                } else {
                    track.lateral_velocity_mps
                },
            };
        }
        seen.len().min(MAX_PEDESTRIANS)
    }
}

/// One predict and update of the constant-velocity filter.
fn filtered(
    previous: Estimate,
    track: &PedestrianTrack,
    now_ns: u64,
    r_yy: f64,
    r_vv: f64,
) -> Estimate {
    let dt = (now_ns - previous.stamp_ns) as f64 * 1e-9;
    let [p_yy, p_yv, p_vv] = previous.covariance;
    // Predict: x = F x, P = F P F' + Q, with F = [1 dt; 0 1] and Q the covariance of a
    // constant acceleration of sigma_a over the interval.
    let q = PEDESTRIAN_ACCEL_SIGMA_MPS2 * PEDESTRIAN_ACCEL_SIGMA_MPS2;
    let y = previous.position_m + previous.velocity_mps * dt;
    let v = previous.velocity_mps;
    let p_yy = p_yy + 2.0 * dt * p_yv + dt * dt * p_vv + q * dt.powi(4) / 4.0;
    let p_yv = p_yv + dt * p_vv + q * dt.powi(3) / 2.0;
    let p_vv = p_vv + q * dt * dt;
    // Update on both measurements: S = P + R, K = P S^-1.
    let (s_yy, s_yv, s_vv) = (p_yy + r_yy, p_yv, p_vv + r_vv);
    let det = s_yy * s_vv - s_yv * s_yv;
    let (i_yy, i_yv, i_vv) = (s_vv / det, -s_yv / det, s_yy / det);
    let k_yy = p_yy * i_yy + p_yv * i_yv;
    let k_yv = p_yy * i_yv + p_yv * i_vv;
    let k_vy = p_yv * i_yy + p_vv * i_yv;
    let k_vv = p_yv * i_yv + p_vv * i_vv;
    let (e_y, e_v) = (track.lateral_position_m - y, track.lateral_velocity_mps - v);
    // P = (I - K) P, kept symmetric.
    let n_yy = (1.0 - k_yy) * p_yy - k_yv * p_yv;
    let n_yv = (1.0 - k_yy) * p_yv - k_yv * p_vv;
    let n_vv = -k_vy * p_yv + (1.0 - k_vv) * p_vv;
    Estimate {
        id: track.id,
        stamp_ns: now_ns,
        position_m: y + k_yy * e_y + k_yv * e_v,
        velocity_mps: v + k_vy * e_y + k_vv * e_v,
        covariance: [n_yy, n_yv, n_vv],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: u64 = 10_000_000;

    fn noise_of(position_sigma_m: f64, velocity_sigma_mps: f64) -> Noise {
        Noise {
            position_sigma_m,
            velocity_sigma_mps,
        }
    }

    fn track(id: u64, y: f64, v: f64) -> PedestrianTrack {
        PedestrianTrack {
            id,
            lateral_position_m: y,
            lateral_velocity_mps: v,
        }
    }

    /// Deterministic noise of standard deviation about `sigma`: a fixed sequence.
    fn noise(k: u64, sigma: f64) -> f64 {
        let x = (k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64;
        sigma * 3f64.sqrt() * (2.0 * x - 1.0)
    }

    fn run(
        filter: &mut PedestrianFilter,
        frames: impl Iterator<Item = (u64, PedestrianTrack)>,
        declared: Noise,
    ) -> Vec<PedestrianTrack> {
        let mut out = [track(0, 0.0, 0.0); MAX_PEDESTRIANS];
        frames
            .map(|(k, seen)| {
                filter.update(&[seen], k * FRAME_NS, declared, &mut out);
                out[0]
            })
            .collect()
    }

    #[test]
    fn a_noisy_velocity_is_steadied_by_the_frames_before_it() {
        let declared = noise_of(0.0, 0.5);
        let mut filter = PedestrianFilter::default();
        // A pedestrian waiting at the curb: her position exact, her velocity noisy.
        let estimates = run(
            &mut filter,
            (0..200).map(|k| (k, track(3, -1.0, noise(k, 0.5)))),
            declared,
        );
        let worst_raw = (20..200).map(|k| noise(k, 0.5).abs()).fold(0.0, f64::max);
        let worst = estimates[20..]
            .iter()
            .map(|e| e.lateral_velocity_mps.abs())
            .fold(0.0, f64::max);
        assert!(worst_raw > 0.7, "{worst_raw}");
        assert!(worst < 0.05, "{worst}");
        assert!(estimates.iter().all(|e| e.id == 3));
    }

    #[test]
    fn a_walker_stepping_off_is_followed_within_a_few_frames() {
        let declared = noise_of(0.0, 0.5);
        let mut filter = PedestrianFilter::default();
        let walker = |k: u64| {
            let t = k as f64 * 0.01;
            let y = -1.0 + 1.2 * (t - 1.0).max(0.0);
            let v = if t > 1.0 { 1.2 } else { 0.0 };
            track(1, y, v + noise(k, 0.5))
        };
        let estimates = run(&mut filter, (0..200).map(|k| (k, walker(k))), declared);
        // Ten frames (0.1 s) after she steps off, the estimate has her walking.
        for e in &estimates[110..] {
            assert!((e.lateral_velocity_mps - 1.2).abs() < 0.15, "{e:?}");
        }
    }

    #[test]
    fn a_declared_exact_velocity_passes_through_and_steadies_the_position() {
        let declared = noise_of(0.3, 0.0);
        let mut filter = PedestrianFilter::default();
        // She turns back at frame 100: the velocity is exact, so the turn is seen at once.
        let truth = |k: u64| {
            let t = k as f64 * 0.01;
            if t <= 1.0 {
                (1.0 + 1.2 * t, 1.2)
            } else {
                (2.2 - 1.2 * (t - 1.0), -1.2)
            }
        };
        let estimates = run(
            &mut filter,
            (0..200).map(|k| {
                let (y, v) = truth(k);
                (k, track(1, y + noise(k, 0.3), v))
            }),
            declared,
        );
        for (k, e) in estimates.iter().enumerate().skip(1) {
            let (y, v) = truth(k as u64);
            assert_eq!(e.lateral_velocity_mps, v, "{k}: {e:?}");
            if k > 30 {
                assert!((e.lateral_position_m - y).abs() < 0.15, "{k}: {e:?}");
            }
        }
    }

    #[test]
    fn a_new_or_forgotten_track_starts_from_its_measurement() {
        let declared = noise_of(0.2, 0.5);
        let mut filter = PedestrianFilter::default();
        let mut out = [track(0, 0.0, 0.0); MAX_PEDESTRIANS];
        filter.update(&[track(1, 2.0, 1.0)], 0, declared, &mut out);
        assert_eq!(out[0], track(1, 2.0, 1.0));
        // Two pedestrians: each her own estimate, in the order seen.
        let n = filter.update(
            &[track(2, 5.0, -1.0), track(1, 2.1, 0.0)],
            FRAME_NS,
            declared,
            &mut out,
        );
        assert_eq!(n, 2);
        assert_eq!(out[0], track(2, 5.0, -1.0));
        assert!(out[1].lateral_velocity_mps > 0.0 && out[1].lateral_velocity_mps < 1.0);
        // Seen again within a second: weighed against what came before.
        filter.update(&[track(1, 2.5, 0.0)], FORGET_AFTER_NS, declared, &mut out);
        assert_ne!(out[0], track(1, 2.5, 0.0));
        // Not seen for longer than a second: forgotten, and taken afresh.
        let later = 2 * FORGET_AFTER_NS + 1;
        filter.update(&[track(1, 9.0, 0.0)], later, declared, &mut out);
        assert_eq!(out[0], track(1, 9.0, 0.0));
        // A clock gone backwards: what was estimated after it is forgotten too.
        filter.update(&[track(1, 4.0, 0.0)], later - FRAME_NS, declared, &mut out);
        assert_eq!(out[0], track(1, 4.0, 0.0));
    }
}
