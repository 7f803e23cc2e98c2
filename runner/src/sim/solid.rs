//! Solid primitives in an object's local frame (z up, origin at the centre of
//! the object's footprint on its support) and exact line/point queries on them.
//!
//! Lines are `o + t d` for all real `t` with `d` not necessarily unit length;
//! a [`Span`] is one interval of `t` inside the solid, with the outward surface
//! normals where the line enters and leaves.

use super::geom::{add_scaled, Vec3};

/// A boundary crossing: line parameter and outward unit normal (local frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Line parameter.
    pub t: f64,
    /// Outward unit normal of the surface there.
    pub normal: Vec3,
}

/// An interval of the line inside a solid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Span {
    /// Where the line enters.
    pub enter: Hit,
    /// Where the line leaves.
    pub exit: Hit,
}

/// A convex or hollow primitive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Solid {
    /// Axis-aligned box `[min, max]`.
    Cuboid {
        /// Lower corner.
        min: Vec3,
        /// Upper corner.
        max: Vec3,
    },
    /// Upright solid cylinder.
    Cylinder {
        /// Axis position (x, y).
        centre: [f64; 2],
        /// Radius.
        radius: f64,
        /// Bottom z.
        z0: f64,
        /// Top z.
        z1: f64,
    },
    /// Sphere.
    Sphere {
        /// Centre.
        centre: Vec3,
        /// Radius.
        radius: f64,
    },
    /// Upright cylindrical cup centred on the z axis: a solid cylinder of
    /// `outer` radius and height `z1` minus the open bore of `inner` radius
    /// above `floor`.
    Tube {
        /// Outer radius.
        outer: f64,
        /// Inner radius.
        inner: f64,
        /// Top z (bottom is 0).
        z1: f64,
        /// Thickness of the bottom.
        floor: f64,
    },
}

const EPS: f64 = 1e-12;

/// Intersects two intervals (keeping the normals of whichever bound wins).
fn intersect(a: Option<Span>, b: Option<Span>) -> Option<Span> {
    let (a, b) = (a?, b?);
    let enter = if a.enter.t >= b.enter.t {
        a.enter
    } else {
        b.enter
    };
    let exit = if a.exit.t <= b.exit.t { a.exit } else { b.exit };
    (enter.t < exit.t).then_some(Span { enter, exit })
}

fn unbounded() -> Span {
    Span {
        enter: Hit {
            t: f64::NEG_INFINITY,
            normal: [0.0; 3],
        },
        exit: Hit {
            t: f64::INFINITY,
            normal: [0.0; 3],
        },
    }
}

/// The slab `lo <= o[axis] + t d[axis] <= hi`.
fn slab(o: Vec3, d: Vec3, axis: usize, lo: f64, hi: f64) -> Option<Span> {
    if d[axis].abs() < EPS {
        return (o[axis] >= lo && o[axis] <= hi).then(unbounded);
    }
    let mut n_lo = [0.0; 3];
    n_lo[axis] = -1.0;
    let mut n_hi = [0.0; 3];
    n_hi[axis] = 1.0;
    let t_lo = (lo - o[axis]) / d[axis];
    let t_hi = (hi - o[axis]) / d[axis];
    let (enter, exit) = if d[axis] > 0.0 {
        (
            Hit {
                t: t_lo,
                normal: n_lo,
            },
            Hit {
                t: t_hi,
                normal: n_hi,
            },
        )
    } else {
        (
            Hit {
                t: t_hi,
                normal: n_hi,
            },
            Hit {
                t: t_lo,
                normal: n_lo,
            },
        )
    };
    Some(Span { enter, exit })
}

/// The infinite upright cylinder `|(x, y) - c| <= r`.
fn radial(o: Vec3, d: Vec3, c: [f64; 2], r: f64) -> Option<Span> {
    let (px, py) = (o[0] - c[0], o[1] - c[1]);
    let a = d[0] * d[0] + d[1] * d[1];
    let cc = px * px + py * py - r * r;
    if a < EPS {
        return (cc <= 0.0).then(unbounded);
    }
    let b = 2.0 * (px * d[0] + py * d[1]);
    let disc = b * b - 4.0 * a * cc;
    if disc <= 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let normal_at = |t: f64| {
        let (x, y) = (px + t * d[0], py + t * d[1]);
        [x / r, y / r, 0.0]
    };
    let t0 = (-b - sq) / (2.0 * a);
    let t1 = (-b + sq) / (2.0 * a);
    Some(Span {
        enter: Hit {
            t: t0,
            normal: normal_at(t0),
        },
        exit: Hit {
            t: t1,
            normal: normal_at(t1),
        },
    })
}

fn flip(h: Hit) -> Hit {
    Hit {
        t: h.t,
        normal: [-h.normal[0], -h.normal[1], -h.normal[2]],
    }
}

/// `a` minus `b`: up to two pieces.
fn difference(a: Option<Span>, b: Option<Span>) -> [Option<Span>; 2] {
    let Some(a) = a else { return [None, None] };
    let Some(b) = b else { return [Some(a), None] };
    if b.exit.t <= a.enter.t || b.enter.t >= a.exit.t {
        return [Some(a), None];
    }
    let first = (a.enter.t < b.enter.t).then(|| Span {
        enter: a.enter,
        exit: flip(b.enter),
    });
    let second = (b.exit.t < a.exit.t).then(|| Span {
        enter: flip(b.exit),
        exit: a.exit,
    });
    [first, second]
}

impl Solid {
    /// The (at most two) intervals of the line `o + t d` inside the solid,
    /// in increasing `t`.
    pub fn spans(&self, o: Vec3, d: Vec3) -> [Option<Span>; 2] {
        match *self {
            Solid::Cuboid { min, max } => {
                let s = intersect(
                    intersect(slab(o, d, 0, min[0], max[0]), slab(o, d, 1, min[1], max[1])),
                    slab(o, d, 2, min[2], max[2]),
                );
                [s, None]
            }
            Solid::Cylinder {
                centre,
                radius,
                z0,
                z1,
            } => [
                intersect(radial(o, d, centre, radius), slab(o, d, 2, z0, z1)),
                None,
            ],
            Solid::Sphere { centre, radius } => {
                let p = [o[0] - centre[0], o[1] - centre[1], o[2] - centre[2]];
                let a = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let b = 2.0 * (p[0] * d[0] + p[1] * d[1] + p[2] * d[2]);
                let c = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] - radius * radius;
                let disc = b * b - 4.0 * a * c;
                if a < EPS || disc <= 0.0 {
                    return [None, None];
                }
                let sq = disc.sqrt();
                let hit = |t: f64| {
                    let q = add_scaled(p, d, t);
                    Hit {
                        t,
                        normal: [q[0] / radius, q[1] / radius, q[2] / radius],
                    }
                };
                [
                    Some(Span {
                        enter: hit((-b - sq) / (2.0 * a)),
                        exit: hit((-b + sq) / (2.0 * a)),
                    }),
                    None,
                ]
            }
            Solid::Tube {
                outer,
                inner,
                z1,
                floor,
            } => {
                let body = intersect(radial(o, d, [0.0, 0.0], outer), slab(o, d, 2, 0.0, z1));
                // The bore extends above the rim so the top stays open.
                let bore = intersect(
                    radial(o, d, [0.0, 0.0], inner),
                    slab(o, d, 2, floor, z1 + 1.0),
                );
                difference(body, bore)
            }
        }
    }

    /// Whether `p` is inside the (closed) solid.
    pub fn contains(&self, p: Vec3) -> bool {
        match *self {
            Solid::Cuboid { min, max } => (0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]),
            Solid::Cylinder {
                centre,
                radius,
                z0,
                z1,
            } => {
                let (x, y) = (p[0] - centre[0], p[1] - centre[1]);
                p[2] >= z0 && p[2] <= z1 && x * x + y * y <= radius * radius
            }
            Solid::Sphere { centre, radius } => {
                let q = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
                q[0] * q[0] + q[1] * q[1] + q[2] * q[2] <= radius * radius
            }
            Solid::Tube {
                outer,
                inner,
                z1,
                floor,
            } => {
                let r2 = p[0] * p[0] + p[1] * p[1];
                p[2] >= 0.0
                    && p[2] <= z1
                    && r2 <= outer * outer
                    && (p[2] <= floor || r2 >= inner * inner)
            }
        }
    }

    /// A sphere `(centre, radius)` enclosing the solid.
    pub fn bounding_sphere(&self) -> (Vec3, f64) {
        match *self {
            Solid::Cuboid { min, max } => {
                let c = [
                    (min[0] + max[0]) / 2.0,
                    (min[1] + max[1]) / 2.0,
                    (min[2] + max[2]) / 2.0,
                ];
                let h = [max[0] - c[0], max[1] - c[1], max[2] - c[2]];
                (c, (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt())
            }
            Solid::Cylinder {
                centre,
                radius,
                z0,
                z1,
            } => {
                let hz = (z1 - z0) / 2.0;
                (
                    [centre[0], centre[1], z0 + hz],
                    (radius * radius + hz * hz).sqrt(),
                )
            }
            Solid::Sphere { centre, radius } => (centre, radius),
            Solid::Tube { outer, z1, .. } => {
                let hz = z1 / 2.0;
                ([0.0, 0.0, hz], (outer * outer + hz * hz).sqrt())
            }
        }
    }
}

/// Merges possibly overlapping spans (any order) into a sorted disjoint union.
pub fn union(mut spans: Vec<Span>) -> Vec<Span> {
    spans.sort_by(|a, b| a.enter.t.total_cmp(&b.enter.t));
    let mut out: Vec<Span> = Vec::with_capacity(spans.len());
    for s in spans {
        match out.last_mut() {
            Some(last) if s.enter.t <= last.exit.t => {
                if s.exit.t > last.exit.t {
                    last.exit = s.exit;
                }
            }
            _ => out.push(s),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_span_and_normals() {
        let b = Solid::Cuboid {
            min: [-0.02, -0.05, 0.0],
            max: [0.02, 0.05, 0.1],
        };
        let [s, none] = b.spans([-1.0, 0.0, 0.05], [1.0, 0.0, 0.0]);
        assert!(none.is_none());
        let s = s.unwrap();
        assert!((s.enter.t - 0.98).abs() < 1e-12 && (s.exit.t - 1.02).abs() < 1e-12);
        assert_eq!(s.enter.normal, [-1.0, 0.0, 0.0]);
        assert_eq!(s.exit.normal, [1.0, 0.0, 0.0]);
        assert!(b.spans([-1.0, 0.0, 0.2], [1.0, 0.0, 0.0])[0].is_none());
    }

    #[test]
    fn tube_has_two_walls_and_a_floor() {
        let t = Solid::Tube {
            outer: 0.04,
            inner: 0.036,
            z1: 0.1,
            floor: 0.01,
        };
        let [a, b] = t.spans([-1.0, 0.0, 0.05], [1.0, 0.0, 0.0]);
        let (a, b) = (a.unwrap(), b.unwrap());
        assert!((a.enter.t - 0.96).abs() < 1e-9 && (a.exit.t - 0.964).abs() < 1e-9);
        assert!(
            (a.exit.normal[0] - 1.0).abs() < 1e-9,
            "inner wall faces the bore"
        );
        assert!((b.enter.t - 1.036).abs() < 1e-9 && (b.exit.t - 1.04).abs() < 1e-9);
        // Looking down the bore we see the floor.
        let f = t.spans([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]);
        let f = f.into_iter().flatten().next().unwrap();
        assert!((f.enter.t - 0.99).abs() < 1e-9 && f.enter.normal == [0.0, 0.0, 1.0]);
        assert!(t.contains([0.038, 0.0, 0.05]) && !t.contains([0.0, 0.0, 0.05]));
        assert!(t.contains([0.0, 0.0, 0.005]));
    }

    #[test]
    fn union_merges() {
        let h = |t| Hit {
            t,
            normal: [0.0; 3],
        };
        let s = |a, b| Span {
            enter: h(a),
            exit: h(b),
        };
        let u = union(vec![s(3.0, 4.0), s(0.0, 2.0), s(1.0, 2.5)]);
        assert_eq!(u.len(), 2);
        assert_eq!(u[0].exit.t, 2.5);
    }
}
