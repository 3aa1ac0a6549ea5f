//! Scripted enemy policies (`docs/WORLD.md`, "Enemy policies"), run at the start of
//! every game loop for every alive enemy, in enemy order.
//!
//! - [`EnemyPolicy::Guard`]: keep the target while it is alive and within `leash` (edge
//!   distance); otherwise, with no target, acquire the closest alive targetable ally within edge
//!   distance `max(weapon range, 3) + acquire_slack`; failing that, retaliate against the last
//!   unit that damaged it if that unit is alive, targetable and within the leash. Without a
//!   target the unit stands where it is (it never walks home).
//! - [`EnemyPolicy::AttackMove`]: keep the target while it is alive and either in weapon reach
//!   or attacking this unit; otherwise drop it and, in the same loop, acquire the closest alive
//!   targetable ally with centre distance `< attack_move_scan + r_t`, failing that the
//!   lowest-index ally whose attack order targets this unit. Without a target, move to the
//!   point (and stand once there).
//! - [`EnemyPolicy::Hunt`]: attack-move whose point is, every loop, the position of the
//!   nearest alive targetable ground ally (ties: lowest index); idle when none is left.
//!
//! "Targetable" means alive and, for an air unit, only by a weapon that hits air (Roach,
//! Reaper and Zealot never target the Overlord). Distance ties go to the lowest ally index.

use super::scenario::EnemyPolicy;
use super::sim::{dist, Order, Unit, World};

#[inline]
fn targetable(e: &Unit, a: &Unit) -> bool {
    match e.stats.weapon {
        Some(w) => a.alive && (a.ground() || w.hits_air),
        None => false,
    }
}

/// Edge-to-edge distance.
#[inline]
fn edge(a: &Unit, b: &Unit) -> f32 {
    dist(a, b) - a.stats.radius - b.stats.radius
}

/// Closest ally targetable by `e` that satisfies `pred` (ties: lowest index).
fn closest(e: &Unit, allies: &[Unit], pred: impl Fn(&Unit) -> bool) -> Option<usize> {
    let mut best: Option<(f32, usize)> = None;
    for (j, a) in allies.iter().enumerate() {
        if targetable(e, a) && pred(a) {
            let d = dist(e, a);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, j));
            }
        }
    }
    best.map(|(_, j)| j)
}

/// Update every alive enemy's order for this loop.
pub(crate) fn update(w: &mut World) {
    let na = w.n_agents;
    for ei in na..w.units.len() {
        let e = w.units[ei];
        if !e.alive || e.stats.weapon.is_none() {
            continue;
        }
        let target = match e.order {
            Order::Attack(t) => Some(t),
            _ => None,
        };
        let order = match w.policy {
            EnemyPolicy::Guard => guard(w, &e, target),
            EnemyPolicy::AttackMove { x, y } => attack_move(w, &e, ei, target, Some((x, y))),
            EnemyPolicy::Hunt => {
                let allies = &w.units[..na];
                let point = closest(&e, allies, |a| a.ground()).map(|j| (allies[j].x, allies[j].y));
                attack_move(w, &e, ei, target, point)
            }
        };
        w.units[ei].order = order;
    }
}

/// The guard rule (see the module docs).
fn guard(w: &World, e: &Unit, mut target: Option<usize>) -> Order {
    let na = w.n_agents;
    let allies = &w.units[..na];
    let weapon = e.stats.weapon.expect("caller checked the weapon");
    if let Some(t) = target {
        let a = &w.units[t];
        if !targetable(e, a) || edge(e, a) > w.cfg.leash {
            target = None;
        }
    }
    if target.is_none() {
        let reach = weapon.range.max(3.0) + w.cfg.acquire_slack;
        target = closest(e, allies, |a| a.ground() && edge(e, a) <= reach);
    }
    if target.is_none() {
        if let Some(t) = e.last_attacker.filter(|&t| t < na) {
            let a = &w.units[t];
            if targetable(e, a) && edge(e, a) <= w.cfg.leash {
                target = Some(t);
            }
        }
    }
    match target {
        Some(t) => Order::Attack(t),
        None => Order::Idle,
    }
}

/// The attack-move rule (see the module docs); `point` None: idle without a target.
fn attack_move(
    w: &World,
    e: &Unit,
    ei: usize,
    mut target: Option<usize>,
    point: Option<(f32, f32)>,
) -> Order {
    let na = w.n_agents;
    let allies = &w.units[..na];
    let weapon = e.stats.weapon.expect("caller checked the weapon");
    let attacking_me = |a: &Unit| a.alive && a.order == Order::Attack(ei);
    if let Some(t) = target {
        let a = &w.units[t];
        let in_reach = dist(e, a) <= weapon.range + e.stats.radius + a.stats.radius;
        if !(targetable(e, a) && (in_reach || attacking_me(a))) {
            target = None;
        }
    }
    if target.is_none() {
        let scan = w.cfg.attack_move_scan;
        target = closest(e, allies, |a| dist(e, a) < scan + a.stats.radius);
    }
    if target.is_none() {
        target = (0..na).find(|&j| targetable(e, &allies[j]) && attacking_me(&allies[j]));
    }
    match (target, point) {
        (Some(t), _) => Order::Attack(t),
        (None, Some((x, y))) => Order::Move(x, y),
        (None, None) => Order::Idle,
    }
}
