//! What the encoder learns to read of the scene's state, and the way back:
//! [`TargetLayout`] turns an environment state into the encoder's target
//! (see the parent module), matches predicted rows to objects, and turns a
//! target back into a state in the dataset's slots.

use serde::{Deserialize, Serialize};
use sidefx_dataset::features::ENVIRONMENT_SLOT_FIELDS;

/// 5 cm: a centre 1 cm off costs 0.04, a wrong colour 1.
pub const POSITION_UNIT: f32 = 0.05;
/// 2 cm.
pub const SIZE_UNIT: f32 = 0.02;

/// Where each target number comes from in the environment state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetLayout {
    /// Numbers per slot.
    pub slot: usize,
    /// Slot indices of objects and of zones.
    pub objects: Vec<usize>,
    pub zones: Vec<usize>,
    /// Offsets in a slot: `is_object`, `is_zone`, `x`, `y`, `z`,
    /// `sin_yaw`, `cos_yaw`, `tilt`, `held`, `half_x`, `half_y`, `half_z`.
    pub fields: [usize; 12],
    /// Offsets of the colour one-hot.
    pub colours: Vec<usize>,
    /// Rows of each colour for objects and for zones.
    pub object_ranks: usize,
    pub zone_ranks: usize,
    /// The colours' field names (`red`, …), for reports.
    #[serde(default)]
    pub colour_names: Vec<String>,
}

/// What the target reads of a slot: every field of sidefx's but the roles
/// (the last four), which a camera cannot tell.
const FIELDS: &[&str] = ENVIRONMENT_SLOT_FIELDS.split_at(12).0;
const UNSEEN: &[&str] = ENVIRONMENT_SLOT_FIELDS.split_at(12).1;
const OBJECT_ROW: usize = 11;
const ZONE_ROW: usize = 5;

impl TargetLayout {
    /// The layout of an environment state named `names` (`slot.field`).
    pub fn from_names(names: &serde_json::Value) -> Result<TargetLayout, String> {
        let names: Vec<&str> = names
            .as_array()
            .ok_or("its `names` are not a list")?
            .iter()
            .map(|v| v.as_str().ok_or("a name is not a string"))
            .collect::<Result<_, _>>()?;
        let split = |n: &str| -> Result<(String, String), String> {
            n.split_once('.')
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .ok_or(format!("name `{n}` is not `slot.field`"))
        };
        let first = split(names.first().ok_or("no names")?)?.0;
        let fields: Vec<String> = names
            .iter()
            .map(|n| split(n))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .take_while(|(s, _)| *s == first)
            .map(|(_, f)| f)
            .collect();
        let slot = fields.len();
        if !names.len().is_multiple_of(slot) {
            return Err(format!(
                "{} names are not whole slots of {slot}",
                names.len()
            ));
        }
        let mut objects = Vec::new();
        let mut zones = Vec::new();
        for (s, chunk) in names.chunks(slot).enumerate() {
            let (prefix, _) = split(chunk[0])?;
            for (i, n) in chunk.iter().enumerate() {
                let (p, f) = split(n)?;
                if p != prefix || f != fields[i] {
                    return Err(format!(
                        "slot {s} names `{n}` where `{prefix}.{}` was expected",
                        fields[i]
                    ));
                }
            }
            if prefix.starts_with("object") {
                objects.push(s);
            } else if prefix.starts_with("zone") {
                zones.push(s);
            } else {
                return Err(format!("slot `{prefix}` is neither an object nor a zone"));
            }
        }
        let at = |f: &str| {
            fields
                .iter()
                .position(|x| x == f)
                .ok_or(format!("no field `{f}` (sidefx's layout: objectN.x, …)"))
        };
        let mut offsets = [0; 12];
        for (o, f) in offsets.iter_mut().zip(FIELDS.iter()) {
            *o = at(f)?;
        }
        let colours: Vec<usize> = (0..slot)
            .filter(|&i| {
                !FIELDS.contains(&fields[i].as_str()) && !UNSEEN.contains(&fields[i].as_str())
            })
            .collect();
        let (object_ranks, zone_ranks) = (objects.len(), zones.len());
        let colour_names = colours.iter().map(|&i| fields[i].clone()).collect();
        Ok(TargetLayout {
            colour_names,
            slot,
            objects,
            zones,
            fields: offsets,
            colours,
            object_ranks,
            zone_ranks,
        })
    }

    /// Colour groups: each colour, then objects of none.
    pub(super) fn groups(&self) -> usize {
        self.colours.len() + 1
    }

    /// Numbers of one colour group.
    pub(super) fn group(&self) -> usize {
        self.object_ranks * OBJECT_ROW + self.zone_ranks * ZONE_ROW
    }

    /// Numbers of the target.
    pub fn len(&self) -> usize {
        self.groups() * self.group()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn colour(&self, s: &[f32]) -> usize {
        self.colours
            .iter()
            .position(|&c| s[c] > 0.5)
            .unwrap_or(self.colours.len())
    }

    /// Rows no larger than the most objects and zones of one colour in
    /// `states` (the training frames' environment states).
    pub fn fitted_to<'a>(mut self, states: impl Iterator<Item = &'a [f32]>) -> TargetLayout {
        let [is_object, is_zone, ..] = self.fields;
        let (mut objects, mut zones) = (0, 0);
        for env in states {
            let count = |slots: &[usize], present: usize| {
                let mut n = vec![0usize; self.groups()];
                for &i in slots {
                    let s = &env[i * self.slot..(i + 1) * self.slot];
                    if s[present] > 0.5 {
                        n[self.colour(s)] += 1;
                    }
                }
                n.into_iter().max().unwrap_or(0)
            };
            objects = objects.max(count(&self.objects, is_object));
            zones = zones.max(count(&self.zones, is_zone));
        }
        self.object_ranks = objects;
        self.zone_ranks = zones;
        self
    }

    /// Every object row: its colour group and rank, and the offsets of its
    /// presence flag and its `x`, `y`.
    pub(super) fn object_rows(
        &self,
    ) -> impl Iterator<Item = ((usize, usize), (usize, usize, usize))> + '_ {
        (0..self.groups()).flat_map(move |g| {
            (0..self.object_ranks).map(move |r| {
                let at = g * self.group() + r * OBJECT_ROW;
                ((g, r), (at, at + 1, at + 2))
            })
        })
    }

    pub(super) fn group_name(&self, g: usize) -> String {
        self.colour_names
            .get(g)
            .cloned()
            .unwrap_or_else(|| "none".into())
    }

    /// The target of one environment state (see the module documentation).
    pub fn target(&self, env: &[f32], out: &mut Vec<f32>) {
        let [
            is_object,
            is_zone,
            x,
            y,
            z,
            sin,
            cos,
            tilt,
            held,
            hx,
            hy,
            hz,
        ] = self.fields;
        // Present slots of colour group `g`, by x.
        let of = |slots: &[usize], present: usize, g: usize| {
            let mut rows: Vec<&[f32]> = slots
                .iter()
                .map(|&s| &env[s * self.slot..(s + 1) * self.slot])
                .filter(|s| s[present] > 0.5 && self.colour(s) == g)
                .collect();
            rows.sort_by(|a, b| a[x].total_cmp(&b[x]));
            rows
        };
        for g in 0..self.groups() {
            let objects = of(&self.objects, is_object, g);
            for r in 0..self.object_ranks {
                let Some(s) = objects.get(r) else {
                    out.extend([0.0; OBJECT_ROW]);
                    continue;
                };
                let yaw = s[sin].atan2(s[cos]);
                out.extend([
                    1.0,
                    s[x],
                    s[y],
                    s[z],
                    (4.0 * yaw).sin(),
                    (4.0 * yaw).cos(),
                    s[tilt],
                    s[held],
                    s[hx],
                    s[hy],
                    s[hz],
                ]);
            }
            let zones = of(&self.zones, is_zone, g);
            for r in 0..self.zone_ranks {
                match zones.get(r) {
                    Some(s) => out.extend([1.0, s[x], s[y], s[hx], s[hy]]),
                    None => out.extend([0.0; ZONE_ROW]),
                }
            }
        }
    }

    /// The weight of each number of `row` (a raw target) in the loss: a
    /// row's presence flag always, its other numbers where it holds an
    /// object — an empty row's zeros are no centre to learn, and learning
    /// them pulls an unsure row's centre off the table.
    pub fn mask(&self, row: &[f32], out: &mut Vec<f32>) {
        let mut at = 0;
        for _ in 0..self.groups() {
            for width in std::iter::repeat_n(OBJECT_ROW, self.object_ranks)
                .chain(std::iter::repeat_n(ZONE_ROW, self.zone_ranks))
            {
                let present = (row[at] > 0.5) as u8 as f32;
                out.push(1.0);
                out.extend(std::iter::repeat_n(present, width - 1));
                at += width;
            }
        }
    }

    /// `target` (a raw target) with each colour's object rows reordered to
    /// fit `pred` (a raw prediction) best: each present object goes to a
    /// different row, the assignment minimising the summed cost of planar
    /// distance (in [`POSITION_UNIT`]s, squared) and the row's doubt
    /// (`1 − presence`, squared); the rows left over are empty. Exact for
    /// up to [`MATCH_EXACT`] rows a colour, greedy (cheapest pair first)
    /// above. Zones keep their order: a colour has at most one or two.
    pub fn matched(&self, pred: &[f32], target: &[f32], out: &mut Vec<f32>) {
        let start = out.len();
        out.extend_from_slice(target);
        let ranks = self.object_ranks;
        for g in 0..self.groups() {
            let row = |r: usize| g * self.group() + r * OBJECT_ROW;
            let objects: Vec<usize> = (0..ranks).filter(|&r| target[row(r)] > 0.5).collect();
            let cost = |p: usize, t: usize| {
                let (a, b) = (&pred[row(p)..], &target[row(t)..]);
                let d = ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)) / POSITION_UNIT.powi(2);
                d + (1.0 - a[0]).powi(2)
            };
            let rows = assign(ranks, objects.len(), &|p, k| cost(p, objects[k]));
            let out = &mut out[start..];
            for r in 0..ranks {
                out[row(r)..row(r) + OBJECT_ROW].fill(0.0);
            }
            for (k, &r) in rows.iter().enumerate() {
                let t = row(objects[k]);
                out[row(r)..row(r) + OBJECT_ROW].copy_from_slice(&target[t..t + OBJECT_ROW]);
            }
        }
    }

    /// Numbers of one environment state in the dataset's slot layout.
    pub fn state_len(&self) -> usize {
        self.slot * (self.objects.len() + self.zones.len())
    }

    /// The environment state, in the dataset's own slot layout, that the
    /// raw target `row` describes: the inverse of [`TargetLayout::target`]
    /// up to what the target leaves out. Each row whose presence flag
    /// exceeds one half fills the next free object (or zone) slot, colour
    /// group by colour group, with its colour, centre, heading (the one of
    /// `4ψ`'s four that lies in (−45°, 45°]), tilt, hold and extents; the
    /// roles stay 0, and so does a zone's height. Rows beyond the
    /// dataset's slots are dropped.
    pub fn state_of(&self, row: &[f32], out: &mut Vec<f32>) {
        let start = out.len();
        out.resize(start + self.state_len(), 0.0);
        let state = &mut out[start..];
        let [
            is_object,
            is_zone,
            x,
            y,
            z,
            sin,
            cos,
            tilt,
            held,
            hx,
            hy,
            hz,
        ] = self.fields;
        let (mut objects, mut zones) = (self.objects.iter(), self.zones.iter());
        let mut at = 0;
        for g in 0..self.groups() {
            for _ in 0..self.object_ranks {
                let r = &row[at..at + OBJECT_ROW];
                at += OBJECT_ROW;
                if r[0] <= 0.5 {
                    continue;
                }
                let Some(&i) = objects.next() else { continue };
                let s = &mut state[i * self.slot..(i + 1) * self.slot];
                let yaw = r[4].atan2(r[5]) / 4.0;
                s[is_object] = 1.0;
                [s[x], s[y], s[z]] = [r[1], r[2], r[3]];
                [s[sin], s[cos]] = [yaw.sin(), yaw.cos()];
                [s[tilt], s[held]] = [r[6], r[7]];
                [s[hx], s[hy], s[hz]] = [r[8], r[9], r[10]];
                if let Some(&c) = self.colours.get(g) {
                    s[c] = 1.0;
                }
            }
            for _ in 0..self.zone_ranks {
                let r = &row[at..at + ZONE_ROW];
                at += ZONE_ROW;
                if r[0] <= 0.5 {
                    continue;
                }
                let Some(&i) = zones.next() else { continue };
                let s = &mut state[i * self.slot..(i + 1) * self.slot];
                s[is_zone] = 1.0;
                [s[x], s[y]] = [r[1], r[2]];
                [s[hx], s[hy]] = [r[3], r[4]];
                if let Some(&c) = self.colours.get(g) {
                    s[c] = 1.0;
                }
            }
        }
    }

    /// Units of the target's numbers: centres and extents in
    /// [`POSITION_UNIT`], half sizes in [`SIZE_UNIT`]; flags, headings and
    /// tilt (rad) as they are. A fixed scale rather than each number's
    /// spread: a rarely set flag would otherwise weigh thousands of times
    /// more than a centre.
    pub(super) fn scales(&self) -> Vec<f32> {
        let (p, h) = (POSITION_UNIT, SIZE_UNIT);
        let object = [1.0, p, p, p, 1.0, 1.0, 1.0, 1.0, h, h, h];
        let zone = [1.0, p, p, p, p];
        let mut out = Vec::with_capacity(self.len());
        for _ in 0..self.groups() {
            for _ in 0..self.object_ranks {
                out.extend(object);
            }
            for _ in 0..self.zone_ranks {
                out.extend(zone);
            }
        }
        out
    }
}

/// Rows a colour may have for [`TargetLayout::matched`] to search every
/// assignment (720 at most).
pub const MATCH_EXACT: usize = 6;

/// The rows (of `rows`) each of `items` goes to, all different, minimising
/// the summed `cost(row, item)`.
fn assign(rows: usize, items: usize, cost: &dyn Fn(usize, usize) -> f32) -> Vec<usize> {
    if items == 0 {
        return Vec::new();
    }
    if rows <= MATCH_EXACT {
        let mut best = (f32::INFINITY, Vec::new());
        let mut taken = vec![false; rows];
        let mut now = Vec::with_capacity(items);
        search(rows, items, cost, (&mut taken, &mut now, 0.0), &mut best);
        return best.1;
    }
    let mut pairs: Vec<(f32, usize, usize)> = (0..rows)
        .flat_map(|r| (0..items).map(move |k| (r, k)))
        .map(|(r, k)| (cost(r, k), r, k))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![usize::MAX; items];
    let mut taken = vec![false; rows];
    for (_, r, k) in pairs {
        if out[k] == usize::MAX && !taken[r] {
            (out[k], taken[r]) = (r, true);
        }
    }
    out
}

/// Depth-first search over assignments, item by item, pruned by the best
/// so far; ties keep the first found (rows in order), so the result is
/// deterministic.
fn search(
    rows: usize,
    items: usize,
    cost: &dyn Fn(usize, usize) -> f32,
    (taken, now, sum): (&mut Vec<bool>, &mut Vec<usize>, f32),
    best: &mut (f32, Vec<usize>),
) {
    if sum >= best.0 {
        return;
    }
    let k = now.len();
    if k == items {
        *best = (sum, now.clone());
        return;
    }
    for r in 0..rows {
        if !taken[r] {
            taken[r] = true;
            now.push(r);
            search(rows, items, cost, (taken, now, sum + cost(r, k)), best);
            now.pop();
            taken[r] = false;
        }
    }
}
