//! A checked scene as the nodes receive it: the protocol's [`World`],
//! fitted to a number format.

use super::{cross, norm, normalize, scale, sub, Scene};
use heapless::Vec as HVec;
use protocol::{Camera, Checker, Light, Material, NumberFormat, Plane, SceneCapacity, Sphere, World};

impl Scene {
    /// Refuses a scene bigger than what every node reported it can hold.
    pub fn check_capacity(&self, cap: &SceneCapacity, reported_by: &str) -> anyhow::Result<()> {
        let f = &self.file;
        let used: Vec<&String> = self.used_materials();
        for (what, have, max) in [
            ("spheres", f.sphere.len(), cap.spheres as usize),
            ("planes", f.plane.len(), cap.planes as usize),
            (
                "lights (suns included)",
                f.light.len() + f.sun.len(),
                cap.lights as usize,
            ),
            ("materials in use", used.len(), cap.materials as usize),
        ] {
            if have > max {
                anyhow::bail!(
                    "{}: scene has {have} {what}, but the nodes hold at most {max} (capacity reported by {reported_by} at enumeration); nothing was sent",
                    self.path.display()
                );
            }
        }
        Ok(())
    }

    /// Materials that objects use, in a fixed order; unused ones are not sent.
    fn used_materials(&self) -> Vec<&String> {
        let f = &self.file;
        let mut names: Vec<&String> = f
            .sphere
            .iter()
            .map(|s| s.material.get_ref())
            .chain(f.plane.iter().map(|p| p.material.get_ref()))
            .collect();
        names.sort();
        names.dedup();
        names
    }

    /// The format to render in: `wanted`, if it meets `target`, or else
    /// (with `None`) the cheapest that does; a scene no format can render
    /// within the target is refused, saying why.
    /// `hard_float` says whether f32 is the cheaper format on the chain.
    pub fn number_format(
        &self,
        wanted: Option<NumberFormat>,
        target: f64,
        hard_float: bool,
    ) -> anyhow::Result<NumberFormat> {
        let m = self.metrics();
        let checked = match wanted {
            Some(n) => crate::fit::check(n, &m, target).map(|_| n),
            None => crate::fit::choose(&m, target, hard_float),
        };
        checked.map_err(|e| anyhow::anyhow!("{}: {e}", self.path.display()))
    }

    /// The world model for the nodes, fitted to `number`. Call
    /// [`Scene::check_capacity`] first.
    pub fn world(&self, number: NumberFormat) -> anyhow::Result<World> {
        let mut w = self.world_as_written(number)?;
        crate::fit::fit(&mut w, self.fit_box());
        Ok(w)
    }

    /// The box the fitting maps onto the format's range: the camera and the
    /// objects (planes by their point). Lights are not in it: a light far
    /// away, as one models the sun, would shrink the objects below the
    /// format's resolution; how far they lie is judged on its own
    /// ([`crate::fit::Metrics::light_reach`]).
    fn fit_box(&self) -> crate::fit::Bounds {
        let f = &self.file;
        let mut b = crate::fit::Bounds::new(f.camera.eye.get());
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            b.add(s.center.get().map(|c| c as f64 - r));
            b.add(s.center.get().map(|c| c as f64 + r));
        }
        for p in &f.plane {
            b.add(p.point.get().map(f64::from));
        }
        b
    }

    /// The farthest light from the box's centre, in half extents of the
    /// box, and which light it is.
    fn light_reach(&self, b: &crate::fit::Bounds) -> Option<(usize, f64)> {
        let c = b.center();
        self.file
            .light
            .iter()
            .enumerate()
            .map(|(i, l)| (i, norm(sub(l.position.get().map(f64::from), c)) / b.half_extent()))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// What the error prediction needs: the box, the smallest feature and
    /// how far away features are for their size.
    pub fn metrics(&self) -> crate::fit::Metrics {
        let f = &self.file;
        let eye = f.camera.eye.get();
        let mut angular = 0.0f64;
        // Which feature sets the ratio, as an error should name it.
        let mut angular_at = String::new();
        let at = |what: String, span: &std::ops::Range<usize>| match self.line(span) {
            Some(line) => format!("{what} at line {line}"),
            None => what,
        };
        let from = at("camera.eye".into(), &f.camera.eye.span);
        let mut widest = |ratio: f64, what: String, span: std::ops::Range<usize>| {
            if ratio > angular {
                angular = ratio;
                angular_at = format!("{} from {from}", at(what, &span));
            }
        };
        for (i, s) in f.sphere.iter().enumerate() {
            let ratio = norm(sub(eye, s.center.get().map(f64::from))) / *s.radius.get_ref() as f64;
            widest(ratio, format!("sphere[{i}]"), s.center.span.clone());
        }
        for (i, p) in f.plane.iter().enumerate() {
            let Some(size) = f
                .materials
                .get(p.material.get_ref())
                .and_then(|m| m.checker.as_ref())
                .map(|c| *c.size.get_ref() as f64)
            else {
                continue;
            };
            let n = p.normal.get().map(f64::from);
            let h = sub(eye, p.point.get().map(f64::from));
            let ratio = (h[0] * n[0] + h[1] * n[1] + h[2] * n[2]).abs() / norm(n) / size;
            widest(ratio, format!("plane[{i}]'s checker"), p.point.span.clone());
        }
        let sample_span = self.width().max(self.height()) as u32 * *f.image.samples.get_ref() as u32;
        // The camera's half height over the rows' samples (see `camera`).
        let half_h = (f.camera.fov.get_ref().to_radians() / 2.0).tan();
        let sample_step = 2.0 * half_h / (self.height() as f64 * *f.image.samples.get_ref() as f64).max(1.0);
        let sample_step_at = at("camera.fov".into(), &f.camera.fov.span());
        let bounds = self.fit_box();
        crate::fit::Metrics {
            light_reach: self.light_reach(&bounds),
            bounds,
            smallest_feature: self.smallest_feature(),
            angular_ratio: angular,
            angular_at,
            sample_span,
            sample_step,
            sample_step_at,
        }
    }

    /// The smallest length the picture depends on: a radius, a checker
    /// square, or the camera's clearance from a sphere's surface.
    pub fn smallest_feature(&self) -> f64 {
        let f = &self.file;
        let eye = f.camera.eye.get();
        let mut m = f64::INFINITY;
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            m = m.min(r);
            let d = norm(sub(eye, s.center.get().map(f64::from)));
            m = m.min((d - r).abs().max(1e-12));
        }
        for c in f.materials.values().filter_map(|m| m.checker.as_ref()) {
            m = m.min(*c.size.get_ref() as f64);
        }
        for p in &f.plane {
            let n = p.normal.get().map(f64::from);
            let h = sub(eye, p.point.get().map(f64::from));
            m = m.min((h[0] * n[0] + h[1] * n[1] + h[2] * n[2]).abs() / norm(n));
        }
        m
    }

    /// The world model exactly as the file gives it, for the f64 reference.
    pub fn world_as_written(&self, number: NumberFormat) -> anyhow::Result<World> {
        let f = &self.file;
        let used = self.used_materials();
        let index = |name: &String| used.iter().position(|n| *n == name).unwrap_or(0) as u8;
        let materials = bounded(
            "materials",
            used.iter().map(|name| {
                let m = &f.materials[*name];
                Material {
                    color: m.color.get(),
                    diffuse: *m.diffuse.get_ref(),
                    specular: *m.specular.get_ref(),
                    shininess: *m.shininess.get_ref(),
                    reflect: *m.reflect.get_ref(),
                    transmit: *m.transmit.get_ref(),
                    ior: *m.ior.get_ref(),
                    checker: m.checker.as_ref().map(|c| Checker {
                        color: c.color.get(),
                        size: *c.size.get_ref(),
                    }),
                }
            }),
        );
        let spheres = bounded(
            "spheres",
            f.sphere.iter().map(|s| Sphere {
                center: s.center.get(),
                radius: *s.radius.get_ref(),
                material: index(s.material.get_ref()),
            }),
        );
        let planes = bounded(
            "planes",
            f.plane.iter().map(|p| {
                let n = p.normal.get().map(f64::from);
                Plane {
                    point: p.point.get(),
                    normal: scale(n, 1.0 / norm(n)).map(|c| c as f32),
                    material: index(p.material.get_ref()),
                }
            }),
        );
        let lights = bounded(
            "lights",
            f.light
                .iter()
                .map(|l| Light {
                    position: l.position.get(),
                    color: l.color.get(),
                    directional: false,
                })
                .chain(f.sun.iter().map(|s| {
                    let d = s.direction.get().map(f64::from);
                    Light {
                        position: scale(d, 1.0 / norm(d)).map(|c| c as f32),
                        color: s.color.get(),
                        directional: true,
                    }
                })),
        );
        // Named at the first one past what the wire holds.
        let past = |field: String, span: Option<&std::ops::Range<usize>>| {
            let span = span.cloned().unwrap_or(0..0);
            move |what: String| anyhow::Error::from(self.err(&span, field, what))
        };
        let (light_n, wire_n) = (f.light.len(), protocol::MAX_LIGHTS);
        let (light_field, light_span) = if wire_n < light_n {
            (
                format!("light[{wire_n}]"),
                f.light.get(wire_n).map(|l| &l.position.span),
            )
        } else {
            let i = wire_n - light_n;
            (format!("sun[{i}]"), f.sun.get(i).map(|l| &l.direction.span))
        };
        let material_past = used.get(protocol::MAX_MATERIALS);
        let (materials, spheres, planes, lights) = (
            materials.map_err(past(
                format!("materials.{}", material_past.map_or("", |n| n.as_str())),
                material_past.map(|n| &f.materials[*n].color.span),
            ))?,
            spheres.map_err(past(
                format!("sphere[{}]", protocol::MAX_SPHERES),
                f.sphere.get(protocol::MAX_SPHERES).map(|s| &s.center.span),
            ))?,
            planes.map_err(past(
                format!("plane[{}]", protocol::MAX_PLANES),
                f.plane.get(protocol::MAX_PLANES).map(|p| &p.point.span),
            ))?,
            lights.map_err(past(light_field, light_span))?,
        );
        Ok(World {
            number,
            width: self.width(),
            height: self.height(),
            camera: self.camera(),
            samples: *f.image.samples.get_ref(),
            adaptive: *f.image.adaptive.get_ref(),
            max_depth: *f.image.max_depth.get_ref(),
            epsilon: (self.fit_box().half_extent() * 1e-4) as f32,
            epsilon_rel: 0.0,
            background: f.image.background.get(),
            ambient: f.image.ambient.get(),
            materials,
            spheres,
            planes,
            lights,
        })
    }

    /// The camera as basis vectors, computed in f64 once, here.
    fn camera(&self) -> Camera {
        let c = &self.file.camera;
        let forward = normalize(sub(c.look_at.get(), c.eye.get()));
        let right = normalize(cross(c.up.get(), forward));
        let up = cross(forward, right);
        let half_h = (c.fov.get_ref().to_radians() / 2.0).tan();
        let half_w = half_h * self.width() as f64 / self.height() as f64;
        let f32s = |v: [f64; 3]| v.map(|x| x as f32);
        Camera {
            eye: f32s(c.eye.get()),
            forward: f32s(forward),
            right: f32s(scale(right, half_w)),
            up: f32s(scale(up, half_h)),
        }
    }
}

/// The items as a fixed-capacity wire list, or the list's name when they
/// do not fit.
fn bounded<T, const N: usize>(what: &'static str, items: impl Iterator<Item = T>) -> Result<HVec<T, N>, String> {
    let mut out = HVec::new();
    let mut count = 0;
    for item in items {
        count += 1;
        // Counted on past the limit, so the message can say how far over it is.
        let _ = out.push(item);
    }
    if count > N {
        return Err(format!("{count} {what}, but the wire format holds {N} at most"));
    }
    Ok(out)
}
