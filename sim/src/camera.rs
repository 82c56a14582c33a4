//! The fixed RGB-D camera: a pinhole model (nalgebra) and an exact renderer.
//!
//! Rendering rasterises the block meshes with a z-buffer, which gives the same depth, colour and
//! per-pixel object id as casting one ray per pixel against the meshes, at a fraction of the
//! cost. The table top (z = 0) is intersected analytically per pixel. Rows are split into bands
//! rendered in parallel; each pixel is written by one band only, so the result does not depend
//! on the thread count.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use opg_common::config::CameraConfig;

use crate::mesh::{BlockMesh, MeshLibrary};
use crate::scene::Pose;
use crate::world::Simulator;

/// Id of pixels that show no object (the table, or no return).
pub const NO_OBJECT: u16 = u16::MAX;

/// Colour of the table top.
pub const TABLE_COLOR: [u8; 3] = [96, 96, 96];

/// Nearest depth rendered, m: triangles closer than this are skipped.
const NEAR: f32 = 0.01;

/// Rows per parallel band.
const BAND_ROWS: usize = 16;

/// The calibrated camera.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    max_depth: f32,
    /// World → camera (x right, y down, z forward: the OpenCV convention).
    world_to_camera: Isometry3<f32>,
    camera_to_world: Isometry3<f32>,
    /// Per pixel: the world direction of the ray whose camera-frame z component is 1, so a
    /// pixel at depth d back-projects to `eye + d · ray`.
    rays: Vec<Vector3<f32>>,
    /// Per pixel: depth of the table plane, or infinity where the ray misses it.
    table_depth: Vec<f32>,
}

/// One rendered RGB-D frame with object ids.
#[derive(Debug, Clone)]
pub struct CameraFrame {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Colour, row-major.
    pub rgb: Vec<[u8; 3]>,
    /// Depth along the optical axis, m; 0 where the sensor has no return.
    pub depth: Vec<f32>,
    /// Object index of the first surface hit, or [`NO_OBJECT`].
    pub ids: Vec<u16>,
}

/// A projected triangle ready for rasterisation.
#[derive(Debug, Clone, Copy)]
struct ScreenTriangle {
    u: [f32; 3],
    v: [f32; 3],
    inv_z: [f32; 3],
    color: [u8; 3],
    id: u16,
    rows: (usize, usize),
}

/// Something to draw: an object's mesh at a pose.
#[derive(Debug, Clone, Copy)]
pub struct RenderItem<'a> {
    /// Object index written into the id image.
    pub id: u16,
    /// The mesh.
    pub mesh: &'a BlockMesh,
    /// Its pose.
    pub pose: Pose,
    /// Its colour.
    pub color: [u8; 3],
}

impl Camera {
    /// Builds the camera from its configuration (validated: `look_at` ≠ `eye`, `up` not
    /// parallel to the view).
    pub fn new(config: &CameraConfig) -> Self {
        let eye = Vector3::from(config.eye);
        let forward = (Vector3::from(config.look_at) - eye).normalize();
        let up = Vector3::from(config.up);
        let up_perp = (up - forward * up.dot(&forward)).normalize();
        let y_axis = -up_perp; // image rows grow downwards
        let x_axis = y_axis.cross(&forward);
        let rotation = Rotation3::from_basis_unchecked(&[x_axis, y_axis, forward]);
        let camera_to_world = Isometry3::from_parts(
            Translation3::from(eye),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        let (width, height) = (config.width as usize, config.height as usize);
        let mut rays = Vec::with_capacity(width * height);
        let mut table_depth = Vec::with_capacity(width * height);
        for row in 0..height {
            for col in 0..width {
                let d_cam = Vector3::new(
                    (col as f32 + 0.5 - config.cx) / config.fx,
                    (row as f32 + 0.5 - config.cy) / config.fy,
                    1.0,
                );
                let d = rotation * d_cam;
                rays.push(d);
                let t = if d.z < -1e-9 {
                    -eye.z / d.z
                } else {
                    f32::INFINITY
                };
                table_depth.push(if t > 0.0 && t <= config.max_depth {
                    t
                } else {
                    f32::INFINITY
                });
            }
        }
        Camera {
            width,
            height,
            fx: config.fx,
            fy: config.fy,
            cx: config.cx,
            cy: config.cy,
            max_depth: config.max_depth,
            world_to_camera: camera_to_world.inverse(),
            camera_to_world,
            rays,
            table_depth,
        }
    }

    /// The camera centre in world coordinates.
    pub fn eye(&self) -> Point3<f32> {
        Point3::from(self.camera_to_world.translation.vector)
    }

    /// Back-projects pixel `index` at `depth` into the world.
    #[inline]
    pub fn back_project(&self, index: usize, depth: f32) -> Vector3<f32> {
        self.camera_to_world.translation.vector + self.rays[index] * depth
    }

    /// Where pixel `index`'s ray crosses the horizontal plane at world height `z`; `None` when
    /// the ray is parallel to it or the plane is behind the camera.
    pub fn ray_at_height(&self, index: usize, z: f32) -> Option<Vector3<f32>> {
        let ray = self.rays[index];
        let eye = self.camera_to_world.translation.vector;
        let t = (z - eye.z) / ray.z;
        (ray.z.abs() > 1e-9 && t > 0.0).then(|| eye + ray * t)
    }

    /// Projects a world point to (column, row, depth) in pixel units; `None` behind the camera.
    pub fn project(&self, p: Vector3<f32>) -> Option<(f32, f32, f32)> {
        let c = self.world_to_camera * Point3::from(p);
        (c.z > NEAR).then(|| {
            (
                self.fx * c.x / c.z + self.cx,
                self.fy * c.y / c.z + self.cy,
                c.z,
            )
        })
    }

    /// Renders every object still in the scene, over the table.
    pub fn render(&self, sim: &Simulator) -> CameraFrame {
        let items = render_items(sim, None);
        self.rasterize(&items, true)
    }

    /// Renders one object alone in its current pose (no table, no other object): the
    /// "comparison area" of ARCHITECTURE §4 from which amodal masks come.
    pub fn render_alone(&self, sim: &Simulator, index: usize) -> CameraFrame {
        let items = render_items(sim, Some(index));
        self.rasterize(&items, false)
    }

    /// Rasterises items into a frame; with `table`, the table plane fills the background.
    pub fn rasterize(&self, items: &[RenderItem<'_>], table: bool) -> CameraFrame {
        let triangles = self.project_items(items);
        let (w, h) = (self.width, self.height);
        let mut depth = if table {
            self.table_depth.clone()
        } else {
            vec![f32::INFINITY; w * h]
        };
        let mut ids = vec![NO_OBJECT; w * h];
        let mut rgb = vec![[0u8; 3]; w * h];
        if table {
            for (c, d) in rgb.iter_mut().zip(&depth) {
                if d.is_finite() {
                    *c = TABLE_COLOR;
                }
            }
        }
        depth
            .par_chunks_mut(w * BAND_ROWS)
            .zip(ids.par_chunks_mut(w * BAND_ROWS))
            .zip(rgb.par_chunks_mut(w * BAND_ROWS))
            .enumerate()
            .for_each(|(band, ((depth, ids), rgb))| {
                let row0 = band * BAND_ROWS;
                let row1 = (row0 + BAND_ROWS).min(h);
                for tri in &triangles {
                    if tri.rows.1 < row0 || tri.rows.0 >= row1 {
                        continue;
                    }
                    rasterize_triangle(tri, w, row0, row1, depth, ids, rgb);
                }
            });
        for d in &mut depth {
            if !d.is_finite() || *d > self.max_depth {
                *d = 0.0;
            }
        }
        CameraFrame {
            width: w,
            height: h,
            rgb,
            depth,
            ids,
        }
    }

    fn project_items(&self, items: &[RenderItem<'_>]) -> Vec<ScreenTriangle> {
        // Light from above and slightly behind the camera; |n·l| because mesh winding is not
        // guaranteed consistent.
        let light = Vector3::new(-0.3, 0.2, 1.0).normalize();
        let mut out = Vec::new();
        for item in items {
            let world: Vec<Vector3<f32>> = item
                .mesh
                .vertices
                .iter()
                .map(|v| {
                    let p = item.pose.transform_point(*v);
                    Vector3::new(p.x, p.y, p.z)
                })
                .collect();
            let cam: Vec<Point3<f32>> = world
                .iter()
                .map(|p| self.world_to_camera * Point3::from(*p))
                .collect();
            for t in &item.mesh.triangles {
                let [a, b, c] = t.map(|k| k as usize);
                if cam[a].z < NEAR || cam[b].z < NEAR || cam[c].z < NEAR {
                    continue;
                }
                let n = (world[b] - world[a]).cross(&(world[c] - world[a]));
                let norm = n.norm();
                if norm < 1e-12 {
                    continue;
                }
                let shade = 0.55 + 0.45 * (n.dot(&light) / norm).abs();
                let color = item
                    .color
                    .map(|ch| (ch as f32 * shade).round().min(255.0) as u8);
                let mut u = [0f32; 3];
                let mut v = [0f32; 3];
                let mut inv_z = [0f32; 3];
                for (k, &i) in [a, b, c].iter().enumerate() {
                    u[k] = self.fx * cam[i].x / cam[i].z + self.cx;
                    v[k] = self.fy * cam[i].y / cam[i].z + self.cy;
                    inv_z[k] = 1.0 / cam[i].z;
                }
                let vmin = v.iter().cloned().fold(f32::INFINITY, f32::min);
                let vmax = v.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let umin = u.iter().cloned().fold(f32::INFINITY, f32::min);
                let umax = u.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                if vmax < 0.0 || umax < 0.0 || vmin > self.height as f32 || umin > self.width as f32
                {
                    continue;
                }
                let row_lo = (vmin - 0.5).ceil().max(0.0) as usize;
                let row_hi = ((vmax - 0.5).floor().min(self.height as f32 - 1.0)).max(-1.0);
                if row_hi < row_lo as f32 {
                    continue;
                }
                out.push(ScreenTriangle {
                    u,
                    v,
                    inv_z,
                    color,
                    id: item.id,
                    rows: (row_lo, row_hi as usize),
                });
            }
        }
        out
    }
}

/// Fills the pixels of `tri` that lie in rows `row0..row1` (the band held in the slices).
fn rasterize_triangle(
    tri: &ScreenTriangle,
    width: usize,
    row0: usize,
    row1: usize,
    depth: &mut [f32],
    ids: &mut [u16],
    rgb: &mut [[u8; 3]],
) {
    let [u0, u1, u2] = tri.u;
    let [v0, v1, v2] = tri.v;
    let area = (u1 - u0) * (v2 - v0) - (v1 - v0) * (u2 - u0);
    if area.abs() < 1e-9 {
        return;
    }
    let inv_area = 1.0 / area;
    let umin = u0.min(u1).min(u2);
    let umax = u0.max(u1).max(u2);
    let col_lo = (umin - 0.5).ceil().max(0.0) as usize;
    let col_hi_f = (umax - 0.5).floor().min(width as f32 - 1.0);
    if col_hi_f < col_lo as f32 {
        return;
    }
    let col_hi = col_hi_f as usize;
    let r_lo = tri.rows.0.max(row0);
    let r_hi = tri.rows.1.min(row1 - 1);
    for row in r_lo..=r_hi {
        let py = row as f32 + 0.5;
        for col in col_lo..=col_hi {
            let px = col as f32 + 0.5;
            // Barycentric weights from edge functions, normalised by the signed area so either
            // winding works.
            let w0 = ((u2 - u1) * (py - v1) - (v2 - v1) * (px - u1)) * inv_area;
            let w1 = ((u0 - u2) * (py - v2) - (v0 - v2) * (px - u2)) * inv_area;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            // Perspective-correct depth: 1/z is linear in screen space.
            let z = 1.0 / (w0 * tri.inv_z[0] + w1 * tri.inv_z[1] + w2 * tri.inv_z[2]);
            let k = (row - row0) * width + col;
            if z < depth[k] {
                depth[k] = z;
                ids[k] = tri.id;
                rgb[k] = tri.color;
            }
        }
    }
}

/// The objects to draw: all in the scene, or just `only`.
fn render_items(sim: &Simulator, only: Option<usize>) -> Vec<RenderItem<'_>> {
    let lib = MeshLibrary::get();
    sim.in_scene()
        .filter(|&i| only.is_none_or(|o| o == i))
        .map(|i| {
            let spec = &sim.objects()[i].spec;
            RenderItem {
                id: i as u16,
                mesh: lib.mesh(spec.mesh),
                pose: sim.pose(i).expect("in-scene objects have poses"),
                color: spec.color,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_point_projects_to_the_principal_point_and_back() {
        let config = CameraConfig::default();
        let camera = Camera::new(&config);
        let target = Vector3::from(config.look_at);
        let (u, v, depth) = camera.project(target).unwrap();
        assert!(
            (u - config.cx).abs() < 1e-3 && (v - config.cy).abs() < 1e-3,
            "({u}, {v})"
        );
        assert!((depth - (Vector3::from(config.eye) - target).norm()).abs() < 1e-5);
        // Back-projecting the pixel through its centre at that depth returns to the point
        // within half a pixel's footprint.
        let (col, row) = (u.floor() as usize, v.floor() as usize);
        let p = camera.back_project(row * camera.width + col, depth);
        assert!((p - target).norm() < 0.5 * depth / config.fx * 2.0, "{p:?}");
    }

    #[test]
    fn image_up_is_the_configured_world_direction() {
        // Default: straight down with world +x up in the image; +x appears at smaller rows.
        let camera = Camera::new(&CameraConfig::default());
        let (_, v_far, _) = camera.project(Vector3::new(-0.4, 0.0, 0.0)).unwrap();
        let (_, v_near, _) = camera.project(Vector3::new(-0.6, 0.0, 0.0)).unwrap();
        assert!(v_far < v_near);
        assert!(
            camera.project(Vector3::new(-0.5, 0.0, 1.0)).is_none(),
            "points behind the camera"
        );
    }

    #[test]
    fn table_fills_the_background_and_blocks_win_the_depth_test() {
        let config = CameraConfig::default();
        let camera = Camera::new(&config);
        let empty = camera.rasterize(&[], true);
        let centre = (config.cy as usize) * camera.width + config.cx as usize;
        assert!(
            (empty.depth[centre] - 0.65).abs() < 1e-4,
            "table depth {}",
            empty.depth[centre]
        );
        assert_eq!(empty.ids[centre], NO_OBJECT);
        let lib = MeshLibrary::get();
        let cube = RenderItem {
            id: 3,
            mesh: lib.mesh(lib.find("4.obj").unwrap()),
            pose: Pose {
                position: rapier3d::math::Vector::new(-0.5, 0.0, 0.025),
                rotation: Default::default(),
            },
            color: [10, 200, 10],
        };
        let frame = camera.rasterize(&[cube], true);
        assert_eq!(frame.ids[centre], 3);
        assert!(
            (frame.depth[centre] - 0.60).abs() < 1e-3,
            "cube top depth {}",
            frame.depth[centre]
        );
    }
}
