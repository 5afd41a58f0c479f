//! Who is in the dome, for imposters: the render thread's record of every user's latest camera
//! view, their atlas layers, and when each person's silhouette was last captured.
//!
//! For each frame of a user (the *viewer*), [`Dome::frame`] answers two questions about every
//! other tracked person: does this camera see them best right now (then this frame captures
//! their silhouette into their layer), and which card to draw for them in this view (their
//! captured silhouette while it is fresh, else the default body). Positions come from each
//! person's own pose stream (frames and pose messages); views from the frames the render
//! thread has rendered. It is plain CPU bookkeeping; the GPU side is
//! [`mrdome_render::imposter_pass`].

use std::collections::HashMap;
use std::time::{Duration, Instant};

use mrdome_protocol::Pose;

use crate::frame_slot::{UserId, is_synthetic};
use mrdome_model::imposter::{self, Card, View};
use mrdome_render::imposter_pass::{ATLAS_LAYERS, BODY_LAYER, MAX_CAPTURES};
use mrdome_render::{Imposter, MAX_CARDS};

/// A captured silhouette older than this gives way to the default body: the person has moved
/// on since anyone saw them.
pub const SILHOUETTE_MAX_AGE: Duration = Duration::from_secs(1);

/// A user's latest rendered camera view.
#[derive(Debug, Clone, Copy)]
struct Seen {
    pose: Pose,
    width: u32,
    height: u32,
    at: Instant,
}

/// The imposters of one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FramePeople {
    /// Cards of the other people, turned toward this camera, nearest first.
    pub imposters: Vec<Imposter>,
    /// Silhouettes this frame captures (cards turned toward this camera).
    pub captures: Vec<Imposter>,
    /// Everyone tracked, the viewer too, as shadow casters (facing +z: the lights turn the
    /// cards toward themselves): at most [`MAX_CARDS`], in the order of their ids, so that
    /// every viewer's frame gives the same casters.
    pub casters: Vec<Imposter>,
}

/// The render thread's view of the people in the dome.
#[derive(Debug)]
pub struct Dome {
    floor_y: f64,
    views: HashMap<UserId, Seen>,
    layers: HashMap<UserId, u32>,
    free_layers: Vec<u32>,
    captured: HashMap<UserId, Instant>,
}

fn eyes(pose: &Pose) -> [f64; 3] {
    pose.position.map(f64::from)
}

impl Dome {
    pub fn new(floor_y: f32) -> Self {
        Self {
            floor_y: f64::from(floor_y),
            views: HashMap::new(),
            layers: HashMap::new(),
            // Popped from the end: layer 1 first.
            free_layers: (1..ATLAS_LAYERS)
                .rev()
                .filter(|&l| l != BODY_LAYER)
                .collect(),
            captured: HashMap::new(),
        }
    }

    /// Records `viewer`'s frame (captured at `pose`, `width` x `height`, at `now`) and works out
    /// its imposters: every person in `tracked` (id and latest pose) but the viewer.
    pub fn frame(
        &mut self,
        viewer: UserId,
        pose: &Pose,
        size: (u32, u32),
        tracked: &[(UserId, Pose)],
        now: Instant,
    ) -> FramePeople {
        // The server's own cameras (the dome output's) see only the virtual world: their
        // views are no one's best view of a person.
        let synthetic = is_synthetic(viewer);
        if !synthetic {
            self.views.insert(
                viewer,
                Seen {
                    pose: *pose,
                    width: size.0,
                    height: size.1,
                    at: now,
                },
            );
        }
        let camera = eyes(pose);
        let mut others: Vec<&(UserId, Pose)> =
            tracked.iter().filter(|(id, _)| *id != viewer).collect();
        let distance2 = |p: &Pose| {
            let e = eyes(p);
            (0..3).map(|i| (e[i] - camera[i]).powi(2)).sum::<f64>()
        };
        others.sort_by(|a, b| distance2(&a.1).total_cmp(&distance2(&b.1)));
        let mut people = FramePeople::default();
        for &(id, person) in others.iter().take(MAX_CARDS) {
            let person_eyes = eyes(person);
            let card = Card::facing(person_eyes, self.floor_y, camera);
            let views: Vec<View<UserId>> = self
                .views
                .iter()
                .filter(|(v, _)| **v != *id)
                .map(|(v, seen)| View {
                    id: *v,
                    pose: seen.pose,
                    width: seen.width,
                    height: seen.height,
                    age_s: now.saturating_duration_since(seen.at).as_secs_f64(),
                })
                .collect();
            let layer = self.layer(*id);
            if let Some(layer) = layer
                && !synthetic
                && people.captures.len() < MAX_CAPTURES
                && imposter::best_view(person_eyes, self.floor_y, &views) == Some(viewer)
            {
                people.captures.push(Imposter { card, layer });
                self.captured.insert(*id, now);
            }
            let layer = match layer {
                Some(layer) if self.fresh(*id, now) => layer,
                _ => BODY_LAYER,
            };
            people.imposters.push(Imposter { card, layer });
        }
        let mut everyone: Vec<&(UserId, Pose)> = tracked.iter().collect();
        everyone.sort_by_key(|(id, _)| *id);
        for &(id, person) in everyone.iter().take(MAX_CARDS) {
            let layer = self
                .layers
                .get(id)
                .copied()
                .filter(|_| self.fresh(*id, now))
                .unwrap_or(BODY_LAYER);
            // Facing +z whoever looks: the same casters in every viewer's frame.
            let card = Card::facing(eyes(person), self.floor_y, eyes(person));
            people.casters.push(Imposter { card, layer });
        }
        people
    }

    /// Whether `id`'s silhouette was captured recently enough to be drawn.
    fn fresh(&self, id: UserId, now: Instant) -> bool {
        self.captured
            .get(&id)
            .is_some_and(|at| now.saturating_duration_since(*at) <= SILHOUETTE_MAX_AGE)
    }

    /// Forgets a user who left and frees their layer.
    pub fn leave(&mut self, id: UserId) {
        self.views.remove(&id);
        self.captured.remove(&id);
        if let Some(layer) = self.layers.remove(&id) {
            self.free_layers.push(layer);
        }
    }

    /// `id`'s atlas layer, given out on first use; `None` once every layer is taken (they are
    /// then drawn as the default body).
    fn layer(&mut self, id: UserId) -> Option<u32> {
        if let Some(layer) = self.layers.get(&id) {
            return Some(*layer);
        }
        let layer = self.free_layers.pop()?;
        self.layers.insert(id, layer);
        Some(layer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{Clock, SystemClock};
    use mrdome_protocol::Intrinsics;

    fn looking(from: [f32; 3], at: [f32; 3]) -> Pose {
        Pose::look_at(from, at, Intrinsics::from_vertical_fov(320, 240, 70.0)).expect("pose")
    }

    #[test]
    fn the_servers_own_camera_sees_people_but_captures_no_one() {
        let mut dome = Dome::new(0.0);
        let ann = looking([0.0, 1.6, 3.0], [0.0, 1.0, -3.0]);
        let bob = looking([0.0, 1.6, -3.0], [0.0, 1.0, 3.0]);
        let eye = looking([0.0, 1.3, 0.5], [0.0, 1.3, -3.0]);
        let tracked = [(1, ann), (2, bob)];
        let now = SystemClock.now();
        let camera = crate::frame_slot::SYNTHETIC_USERS | 7;
        let seen = dome.frame(camera, &eye, (64, 64), &tracked, now);
        assert_eq!(seen.imposters.len(), 2, "both people stand in its view");
        assert!(seen.captures.is_empty(), "its frames capture no silhouette");
        // Nor is its view anyone's best afterwards: Ann's camera captures Bob.
        let a = dome.frame(1, &ann, (320, 240), &tracked, now);
        assert!(!a.captures.is_empty());
        assert!(!dome.views.contains_key(&camera));
    }

    #[test]
    fn the_best_camera_captures_and_everyone_draws_the_capture() {
        let mut dome = Dome::new(0.0);
        let ann = looking([0.0, 1.6, 3.0], [0.0, 1.0, -3.0]);
        let bob = looking([0.0, 1.6, -3.0], [0.0, 1.0, 3.0]);
        // Cid stands behind Ann and to the side, also looking at Bob: Ann's camera is nearer.
        let cid = looking([3.0, 1.6, 5.0], [0.0, 1.0, -3.0]);
        let tracked = [(1, ann), (2, bob), (3, cid)];
        let now = SystemClock.now();
        let size = (320, 240);
        let a = dome.frame(1, &ann, size, &tracked, now);
        let bob_layer = a
            .captures
            .iter()
            .find(|c| c.card.bottom_center[2] < -2.0)
            .expect("Ann's camera captures Bob")
            .layer;
        assert_ne!(bob_layer, BODY_LAYER);
        assert_eq!(a.imposters.len(), 2, "Bob and Cid, not Ann herself");
        // Everyone casts shadows, Ann too, in the order of their ids; Bob with his capture.
        let casters: Vec<[f64; 3]> = a.casters.iter().map(|c| c.card.bottom_center).collect();
        assert_eq!(
            casters,
            [[0.0, 0.0, 3.0], [0.0, 0.0, -3.0], [3.0, 0.0, 5.0]],
            "{casters:?}"
        );
        assert_eq!(a.casters[1].layer, bob_layer);
        assert_eq!(a.casters[0].layer, BODY_LAYER, "nobody has seen Ann yet");
        // Every viewer's frame gives the same cards (the shadow maps are shared); the layers
        // follow who has been captured (Bob's frame captures Ann and Cid).
        let b = dome.frame(2, &bob, size, &tracked, now);
        let cards = |p: &FramePeople| p.casters.iter().map(|c| c.card).collect::<Vec<_>>();
        assert_eq!(cards(&b), cards(&a));
        // Cid's frame: Ann already captured Bob, so Cid draws Bob's capture and captures
        // nothing of Bob.
        let c = dome.frame(3, &cid, size, &tracked, now);
        assert!(c.captures.iter().all(|x| x.layer != bob_layer));
        let drawn: Vec<u32> = c.imposters.iter().map(|i| i.layer).collect();
        assert!(drawn.contains(&bob_layer), "{drawn:?}");
        // Cards face the viewer.
        for i in &c.imposters {
            let n = i.card.normal();
            let to_cid = [
                3.0 - i.card.bottom_center[0],
                0.0,
                5.0 - i.card.bottom_center[2],
            ];
            assert!(n[0] * to_cid[0] + n[2] * to_cid[2] > 0.0);
        }
    }

    #[test]
    fn stale_captures_give_way_to_the_body_and_leaving_frees_the_layer() {
        let mut dome = Dome::new(0.0);
        let ann = looking([0.0, 1.6, 3.0], [0.0, 1.0, -3.0]);
        let bob = looking([0.0, 1.6, -3.0], [0.0, 1.0, 3.0]);
        let t0 = SystemClock.now();
        let a = dome.frame(1, &ann, (320, 240), &[(1, ann), (2, bob)], t0);
        assert_eq!(a.captures.len(), 1);
        let layer = a.captures[0].layer;
        // Later, Ann's camera turned away and nobody else sees Bob.
        let away = looking([0.0, 1.6, 3.0], [0.0, 1.0, 9.0]);
        let later = t0 + SILHOUETTE_MAX_AGE + Duration::from_millis(10);
        let a = dome.frame(1, &away, (320, 240), &[(1, away), (2, bob)], later);
        assert!(a.captures.is_empty());
        assert_eq!(a.imposters[0].layer, BODY_LAYER);
        dome.leave(2);
        assert_eq!(dome.layer(7), Some(layer), "the layer is given out again");
    }

    #[test]
    fn layers_run_out_into_the_body_not_a_panic() {
        let mut dome = Dome::new(0.0);
        for id in 0..u64::from(ATLAS_LAYERS) + 5 {
            let layer = dome.layer(id);
            if id < u64::from(ATLAS_LAYERS) - 1 {
                assert!(layer.is_some_and(|l| l != BODY_LAYER && l < ATLAS_LAYERS));
            } else {
                assert_eq!(layer, None);
            }
        }
    }
}
