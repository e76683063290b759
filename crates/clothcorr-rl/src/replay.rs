//! The replay buffer: a ring of [`Transition`]s, sampled with a seed, saved with the checkpoint
//! as an `.npz` numpy opens.
//!
//! `replay.npz` keys (T transitions, N points each, C feature channels):
//! `obs_positions` (T,N,3) f32 m, `obs_features` (T,N,C) f32, `obs_pickable` (T,) i64,
//! `next_positions`, `next_features`, `next_pickable` (the same for the next observation),
//! `pick` (T,) i64 (an index into the observation's points), `motion` (T,3) f32 in [−1, 1],
//! `reward` (T,) f32, `done` (T,) u8, `demo` (T,) u8 (1: a demonstration made it), and
//! `cursor` (1,) i64 / `capacity` (1,) i64 of the ring.

use std::path::Path;

use clothcorr_policies::hac::HacObservation;
use nalgebra::Point3;
use ndarray::{Array1, Array2, Array3};
use rand::Rng;

use crate::RlError;
use crate::td3::Transition;

fn obs_of(x: &Transition) -> &HacObservation {
    &x.obs
}

fn next_of(x: &Transition) -> &HacObservation {
    &x.next
}

/// A ring buffer of transitions.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    items: Vec<Transition>,
    cursor: usize,
}

impl ReplayBuffer {
    /// An empty buffer that keeps the last `capacity` transitions.
    pub fn new(capacity: usize) -> Result<Self, RlError> {
        if capacity == 0 {
            return Err(RlError::Config("the replay buffer needs a capacity above 0".into()));
        }
        Ok(Self { capacity, items: Vec::new(), cursor: 0 })
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Adds `t`, replacing the oldest once full. Every transition must have the shape of the
    /// first.
    pub fn push(&mut self, t: Transition) -> Result<(), RlError> {
        if let Some(first) = self.items.first() {
            let same = |a: &HacObservation, b: &HacObservation| {
                a.len() == b.len() && a.channels == b.channels
            };
            if !same(&first.obs, &t.obs) || !same(&first.next, &t.next) {
                return Err(RlError::Config(format!(
                    "a transition of {} points × {} channels does not fit a buffer of {} × {}",
                    t.obs.len(),
                    t.obs.channels,
                    first.obs.len(),
                    first.obs.channels
                )));
            }
        }
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.cursor] = t;
        }
        self.cursor = (self.cursor + 1) % self.capacity;
        Ok(())
    }

    /// `count` transitions drawn uniformly (with replacement) by `rng`.
    pub fn sample<'a>(&'a self, count: usize, rng: &mut impl Rng) -> Vec<&'a Transition> {
        if self.items.is_empty() {
            return Vec::new();
        }
        (0..count).map(|_| &self.items[rng.random_range(0..self.items.len())]).collect()
    }

    /// The demonstrations it holds.
    pub fn demos(&self) -> Vec<&Transition> {
        self.items.iter().filter(|t| t.demo).collect()
    }

    /// Writes the buffer to `path` atomically (the keys in the module's docs).
    pub fn save(&self, path: &Path) -> Result<(), RlError> {
        let t = self.items.len();
        let (n, c, nn, cn) = match self.items.first() {
            Some(f) => (f.obs.len(), f.obs.channels, f.next.len(), f.next.channels),
            None => (0, 0, 0, 0),
        };
        let pos = |f: &dyn for<'t> Fn(&'t Transition) -> &'t HacObservation, n: usize| {
            let v: Vec<f32> = self
                .items
                .iter()
                .flat_map(|x| f(x).positions.iter().flat_map(|p| [p.x, p.y, p.z]))
                .collect();
            Array3::from_shape_vec((t, n, 3), v)
        };
        let feat =
            |f: &dyn for<'t> Fn(&'t Transition) -> &'t HacObservation, n: usize, c: usize| {
                let v: Vec<f32> =
                    self.items.iter().flat_map(|x| f(x).features.iter().copied()).collect();
                Array3::from_shape_vec((t, n, c), v)
            };
        let shape = |e: ndarray::ShapeError| RlError::Config(format!("replay buffer shapes: {e}"));
        let arrays = (
            pos(&obs_of, n).map_err(shape)?,
            feat(&obs_of, n, c).map_err(shape)?,
            pos(&next_of, nn).map_err(shape)?,
            feat(&next_of, nn, cn).map_err(shape)?,
        );
        let ints = |f: &dyn Fn(&Transition) -> i64| Array1::from_iter(self.items.iter().map(f));
        let motion = Array2::from_shape_vec(
            (t, 3),
            self.items.iter().flat_map(|x| x.motion).collect::<Vec<f32>>(),
        )
        .map_err(shape)?;
        clothcorr_io::write_npz_atomic(path, |npz| {
            npz.add("obs_positions", &arrays.0)?;
            npz.add("obs_features", &arrays.1)?;
            npz.add("obs_pickable", &ints(&|x| x.obs.pickable as i64))?;
            npz.add("next_positions", &arrays.2)?;
            npz.add("next_features", &arrays.3)?;
            npz.add("next_pickable", &ints(&|x| x.next.pickable as i64))?;
            npz.add("pick", &ints(&|x| x.pick as i64))?;
            npz.add("motion", &motion)?;
            npz.add("reward", &Array1::from_iter(self.items.iter().map(|x| x.reward)))?;
            npz.add("done", &Array1::from_iter(self.items.iter().map(|x| u8::from(x.done))))?;
            npz.add("demo", &Array1::from_iter(self.items.iter().map(|x| u8::from(x.demo))))?;
            npz.add("cursor", &Array1::from_vec(vec![self.cursor as i64]))?;
            npz.add("capacity", &Array1::from_vec(vec![self.capacity as i64]))?;
            Ok(())
        })
        .map_err(|e| RlError::io(path, e))
    }

    /// Reads a buffer [`Self::save`] wrote; a malformed file is an error naming the key.
    pub fn load(path: &Path) -> Result<Self, RlError> {
        let mut npz = clothcorr_io::open_npz(path).map_err(|e| match e {
            clothcorr_io::NpzError::Io { source, .. } => RlError::io(path, source),
            other => RlError::Replay { path: path.to_owned(), problem: other.problem() },
        })?;
        let bad = |key: &str, problem: String| RlError::Replay {
            path: path.to_owned(),
            problem: format!("{key}: {problem}"),
        };
        macro_rules! read {
            ($key:literal, $ty:ty) => {{
                let a: $ty = npz.by_name($key).map_err(|e| bad($key, e.to_string()))?;
                a
            }};
        }
        let op: Array3<f32> = read!("obs_positions", Array3<f32>);
        let of: Array3<f32> = read!("obs_features", Array3<f32>);
        let ok: Array1<i64> = read!("obs_pickable", Array1<i64>);
        let np: Array3<f32> = read!("next_positions", Array3<f32>);
        let nf: Array3<f32> = read!("next_features", Array3<f32>);
        let nk: Array1<i64> = read!("next_pickable", Array1<i64>);
        let pick: Array1<i64> = read!("pick", Array1<i64>);
        let motion: Array2<f32> = read!("motion", Array2<f32>);
        let reward: Array1<f32> = read!("reward", Array1<f32>);
        let done: Array1<u8> = read!("done", Array1<u8>);
        let demo: Array1<u8> = read!("demo", Array1<u8>);
        let cursor: Array1<i64> = read!("cursor", Array1<i64>);
        let capacity: Array1<i64> = read!("capacity", Array1<i64>);
        let t = op.shape()[0];
        let lens = [
            of.shape()[0],
            ok.len(),
            np.shape()[0],
            nf.shape()[0],
            nk.len(),
            pick.len(),
            motion.shape()[0],
            reward.len(),
            done.len(),
            demo.len(),
        ];
        if lens.iter().any(|&l| l != t)
            || op.shape()[2] != 3
            || np.shape()[2] != 3
            || motion.shape()[1] != 3
            || of.shape()[1] != op.shape()[1]
            || nf.shape()[1] != np.shape()[1]
        {
            return Err(bad("shapes", format!("arrays of {t} transitions disagree: {lens:?}")));
        }
        let capacity = capacity.first().copied().unwrap_or(0);
        let cursor = cursor.first().copied().unwrap_or(0);
        if capacity <= 0 || (t as i64) > capacity || cursor < 0 || cursor >= capacity {
            return Err(bad(
                "capacity",
                format!("capacity {capacity}, cursor {cursor}, {t} items"),
            ));
        }
        let observation = |pos: &Array3<f32>, feat: &Array3<f32>, k: usize, pickable: i64| {
            let n = pos.shape()[1];
            let c = feat.shape()[2];
            let positions: Vec<Point3<f32>> = (0..n)
                .map(|i| Point3::new(pos[[k, i, 0]], pos[[k, i, 1]], pos[[k, i, 2]]))
                .collect();
            let features: Vec<f32> = (0..n)
                .flat_map(|i| (0..c).map(move |j| (i, j)))
                .map(|(i, j)| feat[[k, i, j]])
                .collect();
            if pickable <= 0 || pickable as usize > n {
                return Err(bad("pickable", format!("{pickable} of {n} points")));
            }
            Ok(HacObservation { positions, features, pickable: pickable as usize, channels: c })
        };
        let mut items = Vec::with_capacity(t);
        for k in 0..t {
            let obs = observation(&op, &of, k, ok[k])?;
            let next = observation(&np, &nf, k, nk[k])?;
            if pick[k] < 0 || pick[k] as usize >= obs.pickable {
                return Err(bad("pick", format!("transition {k} picks {}", pick[k])));
            }
            items.push(Transition {
                obs,
                pick: pick[k] as usize,
                motion: [motion[[k, 0]], motion[[k, 1]], motion[[k, 2]]],
                reward: reward[k],
                done: done[k] != 0,
                next,
                demo: demo[k] != 0,
            });
        }
        Ok(Self { capacity: capacity as usize, items, cursor: cursor as usize })
    }
}
