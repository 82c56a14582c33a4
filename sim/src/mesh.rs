//! The eight VPG toy blocks: triangle meshes for rendering and collision shapes for physics.
//!
//! Meshes are embedded in the binary (`sim/assets/vpg-blocks`, BSD-2-Clause, VPG). Each is
//! re-centred on its bounding box as ARCHITECTURE §4 states. Convex blocks collide as their convex
//! hull; a block whose hull is noticeably larger than the mesh (the arch `1.obj`) collides as a
//! convex decomposition, computed once per process.

use std::sync::OnceLock;

use rapier3d::math::Vector as Vec3;
use rapier3d::prelude::SharedShape;

use crate::error::SimError;

/// Index of a block mesh in the [`MeshLibrary`] (0..8, in file-name order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MeshId(pub u8);

/// A block mesh, centred on its bounding box.
#[derive(Debug)]
pub struct BlockMesh {
    /// File name as case files name it, e.g. `"4.obj"`.
    pub name: &'static str,
    /// Vertices in the mesh's own axes, metres.
    pub vertices: Vec<Vec3>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// Half the bounding-box size along the mesh axes.
    pub half_extents: Vec3,
    /// The fixed rotation `C` that maps mesh axes into a case file's shape frame (ARCHITECTURE §4):
    /// a vertex `v` lands at `p + R·C·v`. Stored row-major.
    pub case_frame: [[f32; 3]; 3],
    /// The collision shape (convex hull or convex decomposition), in mesh axes.
    pub shape: SharedShape,
    /// Solid volume of the mesh, m³.
    pub volume: f32,
}

/// All block meshes, loaded once per process.
#[derive(Debug)]
pub struct MeshLibrary {
    meshes: Vec<BlockMesh>,
}

const SOURCES: [(&str, &str, [[f32; 3]; 3]); 8] = [
    (
        "0.obj",
        include_str!("../assets/vpg-blocks/0.obj"),
        [[0., 0., 1.], [0., -1., 0.], [1., 0., 0.]],
    ),
    (
        "1.obj",
        include_str!("../assets/vpg-blocks/1.obj"),
        [[0., 0., 1.], [0., 1., 0.], [-1., 0., 0.]],
    ),
    (
        "2.obj",
        include_str!("../assets/vpg-blocks/2.obj"),
        [[1., 0., 0.], [0., 0., -1.], [0., 1., 0.]],
    ),
    (
        "3.obj",
        include_str!("../assets/vpg-blocks/3.obj"),
        [[0., 0., 1.], [0., 1., 0.], [-1., 0., 0.]],
    ),
    (
        "4.obj",
        include_str!("../assets/vpg-blocks/4.obj"),
        [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.]],
    ),
    (
        "6.obj",
        include_str!("../assets/vpg-blocks/6.obj"),
        [[1., 0., 0.], [0., -1., 0.], [0., 0., -1.]],
    ),
    (
        "7.obj",
        include_str!("../assets/vpg-blocks/7.obj"),
        [[0., 0., -1.], [-1., 0., 0.], [0., 1., 0.]],
    ),
    (
        "8.obj",
        include_str!("../assets/vpg-blocks/8.obj"),
        [[0., 0., 1.], [-1., 0., 0.], [0., -1., 0.]],
    ),
];

/// A hull more than this much larger than the mesh means the block is not convex.
const CONCAVITY_TOLERANCE: f32 = 1.03;

impl MeshLibrary {
    /// The process-wide library (parsed and decomposed on first use).
    pub fn get() -> &'static MeshLibrary {
        static LIBRARY: OnceLock<MeshLibrary> = OnceLock::new();
        LIBRARY.get_or_init(|| {
            let meshes = SOURCES
                .iter()
                .map(|(name, text, frame)| {
                    BlockMesh::from_obj(name, text, *frame)
                        .expect("embedded block meshes are valid")
                })
                .collect();
            MeshLibrary { meshes }
        })
    }

    /// The mesh with this id.
    pub fn mesh(&self, id: MeshId) -> &BlockMesh {
        &self.meshes[id.0 as usize]
    }

    /// Number of meshes.
    pub fn len(&self) -> usize {
        self.meshes.len()
    }

    /// Always false: the library holds the eight blocks.
    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    /// Looks a mesh up by its file name (`"4.obj"`).
    pub fn find(&self, name: &str) -> Option<MeshId> {
        self.meshes
            .iter()
            .position(|m| m.name == name)
            .map(|i| MeshId(i as u8))
    }

    /// The file names, for error messages.
    pub fn names(&self) -> Vec<&'static str> {
        self.meshes.iter().map(|m| m.name).collect()
    }
}

impl BlockMesh {
    /// Parses a Wavefront OBJ (`v` and `f` records; polygons are fanned into triangles).
    pub fn from_obj(
        name: &'static str,
        text: &str,
        case_frame: [[f32; 3]; 3],
    ) -> Result<Self, SimError> {
        let bad = |line: usize, what: &str| SimError::Mesh {
            mesh: name.to_string(),
            line,
            message: what.to_string(),
        };
        let mut vertices = Vec::new();
        let mut triangles = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let mut parts = raw.split_whitespace();
            match parts.next() {
                Some("v") => {
                    let c: Vec<f32> = parts
                        .take(3)
                        .map(|p| p.parse::<f32>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| bad(line_no, "vertex coordinate is not a number"))?;
                    if c.len() != 3 || c.iter().any(|x| !x.is_finite()) {
                        return Err(bad(line_no, "vertex needs three finite coordinates"));
                    }
                    vertices.push(Vec3::new(c[0], c[1], c[2]));
                }
                Some("f") => {
                    let idx: Vec<u32> = parts
                        .map(|p| p.split('/').next().unwrap_or("").parse::<u32>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| bad(line_no, "face index is not a positive integer"))?;
                    if idx.len() < 3 || idx.contains(&0) {
                        return Err(bad(line_no, "face needs at least three 1-based indices"));
                    }
                    for k in 1..idx.len() - 1 {
                        triangles.push([idx[0] - 1, idx[k] - 1, idx[k + 1] - 1]);
                    }
                }
                _ => {}
            }
        }
        if vertices.len() < 4 || triangles.is_empty() {
            return Err(bad(0, "mesh has too few vertices or no faces"));
        }
        if triangles
            .iter()
            .flatten()
            .any(|&k| k as usize >= vertices.len())
        {
            return Err(bad(0, "face refers to a vertex that does not exist"));
        }
        let (lo, hi) = vertices.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), v| (lo.min(*v), hi.max(*v)),
        );
        let centre = (lo + hi) * 0.5;
        for v in &mut vertices {
            *v -= centre;
        }
        let half_extents = (hi - lo) * 0.5;
        let volume = signed_volume(&vertices, &triangles).abs();
        let hull =
            SharedShape::convex_hull(&vertices).ok_or_else(|| bad(0, "convex hull failed"))?;
        let hull_volume = hull.mass_properties(1.0).mass();
        let shape = if hull_volume > volume * CONCAVITY_TOLERANCE {
            SharedShape::convex_decomposition(&vertices, &triangles)
        } else {
            hull
        };
        Ok(BlockMesh {
            name,
            vertices,
            triangles,
            half_extents,
            case_frame,
            shape,
            volume,
        })
    }

    /// Whether the collision shape is a decomposition (the mesh is not convex).
    pub fn is_decomposed(&self) -> bool {
        self.shape.as_compound().is_some()
    }
}

/// Volume enclosed by a closed triangle mesh (divergence theorem); sign follows the winding.
fn signed_volume(vertices: &[Vec3], triangles: &[[u32; 3]]) -> f32 {
    triangles
        .iter()
        .map(|t| {
            let (a, b, c) = (
                vertices[t[0] as usize],
                vertices[t[1] as usize],
                vertices[t[2] as usize],
            );
            a.dot(b.cross(c)) / 6.0
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_blocks_load_centred_with_expected_sizes() {
        let lib = MeshLibrary::get();
        assert_eq!(lib.len(), 8);
        let cube = lib.mesh(lib.find("4.obj").unwrap());
        assert!((cube.half_extents - Vec3::splat(0.025)).abs().max_element() < 1e-3);
        assert!((cube.volume - 0.05f32.powi(3)).abs() < 0.05 * 0.05f32.powi(3));
        assert!(!cube.is_decomposed());
        let arch = lib.mesh(lib.find("1.obj").unwrap());
        assert!(
            arch.is_decomposed(),
            "the arch is not convex and needs a decomposition"
        );
    }

    #[test]
    fn malformed_obj_is_an_error_naming_the_line() {
        let err = BlockMesh::from_obj(
            "x.obj",
            "v 0 0 0\nv 1 nope 0\n",
            [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.]],
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("x.obj") && err.to_string().contains("line 2"),
            "{err}"
        );
    }
}
