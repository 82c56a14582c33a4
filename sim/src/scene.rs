//! What a scene is made of: object specifications (mesh, colour, label, pose) and the palettes.

use rapier3d::glamx::{EulerRot, Mat3, Quat};
use rapier3d::math::Vector as Vec3;
use serde::Serialize;

use crate::mesh::MeshId;

/// The pose of a block's mesh frame in the world: a mesh vertex `v` lands at
/// `position + rotation · v`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Centre of the mesh's bounding box, metres.
    pub position: Vec3,
    /// Rotation of the mesh axes.
    pub rotation: Quat,
}

impl Pose {
    /// A pose from a case-file line: shape-frame position and Euler angles with
    /// R = Rx(α)·Ry(β)·Rz(γ), composed with the mesh's frame fix `C` (row-major).
    pub fn from_case(position: [f32; 3], euler: [f32; 3], case_frame: [[f32; 3]; 3]) -> Self {
        let r = Quat::from_euler(EulerRot::XYZ, euler[0], euler[1], euler[2]);
        let c = Quat::from_mat3(&Mat3::from_cols_array_2d(&case_frame).transpose());
        Pose {
            position: Vec3::from_array(position),
            rotation: (r * c).normalize(),
        }
    }

    /// The case-file Euler angles (α, β, γ) of this pose for a mesh with frame fix `C`.
    pub fn case_euler(&self, case_frame: [[f32; 3]; 3]) -> [f32; 3] {
        let c = Quat::from_mat3(&Mat3::from_cols_array_2d(&case_frame).transpose());
        let r = self.rotation * c.inverse();
        let (a, b, g) = r.to_euler(EulerRot::XYZ);
        [a, b, g]
    }

    /// Maps a point given in mesh axes into the world.
    pub fn transform_point(&self, v: Vec3) -> Vec3 {
        self.position + self.rotation * v
    }
}

/// One object to place in a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    /// Which block.
    pub mesh: MeshId,
    /// Surface colour, sRGB.
    pub color: [u8; 3],
    /// GTI label (`block`, `red`, ...) when the object came from a GTI preset or palette.
    pub label: Option<String>,
    /// Where it is.
    pub pose: Pose,
}

/// Colour palettes of ARCHITECTURE §4.
pub mod palette {
    /// The ten VPG colours, in VPG's order.
    pub const VPG: [(&str, [u8; 3]); 10] = [
        ("blue", [78, 121, 167]),
        ("green", [89, 161, 79]),
        ("brown", [156, 117, 95]),
        ("orange", [242, 142, 43]),
        ("yellow", [237, 201, 72]),
        ("gray", [186, 176, 172]),
        ("red", [255, 87, 89]),
        ("purple", [176, 122, 161]),
        ("cyan", [118, 183, 178]),
        ("pink", [255, 157, 167]),
    ];

    /// GTI labels. `block` is the gray obstacle colour; the others are target colours.
    /// ARCHITECTURE §4 gives block gray and names the rest; red..blue reuse the VPG shades of the same
    /// name, and indigo and violet (not in VPG) are chosen to stay distinct from them.
    pub const GTI_LABELS: [&str; 8] = [
        "block", "red", "orange", "yellow", "green", "blue", "indigo", "violet",
    ];

    /// The colour of a GTI label.
    pub fn gti_label_color(label: &str) -> Option<[u8; 3]> {
        Some(match label {
            "block" => [184, 179, 168],
            "red" => [255, 87, 89],
            "orange" => [242, 142, 43],
            "yellow" => [237, 201, 72],
            "green" => [89, 161, 79],
            "blue" => [78, 121, 167],
            "indigo" => [75, 70, 160],
            "violet" => [160, 90, 200],
            _ => return None,
        })
    }
}

/// Which palette random scenes colour their objects from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Palette {
    /// The ten VPG colours, assigned in a shuffled cycle.
    Vpg,
    /// GTI style: coloured labels interleaved with gray `block` obstacles, as GTI's random lists.
    Gti,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::MeshLibrary;

    #[test]
    fn case_frames_are_proper_rotations_and_euler_round_trips() {
        let lib = MeshLibrary::get();
        for i in 0..lib.len() {
            let m = lib.mesh(MeshId(i as u8));
            let c = Mat3::from_cols_array_2d(&m.case_frame).transpose();
            assert!(
                (c.determinant() - 1.0).abs() < 1e-6,
                "{} C is not a rotation",
                m.name
            );
            let euler = [0.3, -1.1, 2.4];
            let pose = Pose::from_case([-0.5, 0.0, 0.03], euler, m.case_frame);
            let back = Pose::from_case(
                [-0.5, 0.0, 0.03],
                pose.case_euler(m.case_frame),
                m.case_frame,
            );
            assert!(
                pose.rotation.angle_between(back.rotation) < 1e-4,
                "{}",
                m.name
            );
        }
    }

    #[test]
    fn case_rotation_is_rx_ry_rz_times_c() {
        // α = 90° about x maps y to z; with C = identity (4.obj) a mesh +y vertex goes up.
        let identity = [[1., 0., 0.], [0., 1., 0.], [0., 0., 1.]];
        let pose = Pose::from_case(
            [0.0, 0.0, 0.0],
            [std::f32::consts::FRAC_PI_2, 0.0, 0.0],
            identity,
        );
        let p = pose.transform_point(Vec3::new(0.0, 1.0, 0.0));
        assert!((p - Vec3::new(0.0, 0.0, 1.0)).length() < 1e-6);
        // Composition order: Rx then Ry then Rz applied to the vector last-first.
        let pose = Pose::from_case([0.0; 3], [0.2, 0.5, -0.7], identity);
        let m =
            Mat3::from_rotation_x(0.2) * Mat3::from_rotation_y(0.5) * Mat3::from_rotation_z(-0.7);
        let v = Vec3::new(0.1, -0.2, 0.3);
        assert!((pose.transform_point(v) - m * v).length() < 1e-6);
        // C row-major: 0.obj's C maps mesh x to world z.
        let c0 = [[0., 0., 1.], [0., -1., 0.], [1., 0., 0.]];
        let pose = Pose::from_case([0.0; 3], [0.0; 3], c0);
        assert!((pose.transform_point(Vec3::X) - Vec3::Z).length() < 1e-6);
    }
}
