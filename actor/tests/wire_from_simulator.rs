//! What the actor sends: real simulator heightmaps through the wire codec.

use opg_common::config::SimConfig;
use opg_common::transition::Heightmaps;
use opg_ipc::wire;
use opg_sim::{Palette, Perception, Simulator};

#[test]
fn real_heightmaps_compress_at_least_threefold_on_the_wire() {
    let cfg = SimConfig::default();
    let sim = Simulator::random(&cfg, 30, Palette::Vpg, 11).unwrap();
    let perception = Perception::new(&cfg);
    let obs = perception.observe(&sim);
    let target = sim.in_scene().next().unwrap();
    let m = perception.masks(&sim, &obs, target).unwrap();
    let hm = &obs.heightmap;
    let planes = obs.wire_heightmaps(Some(&m));
    let mut t = wire::fixtures::transition(hm.size as u16, 1, false);
    t.state = planes.clone();
    t.next_state = Some(planes);
    let bytes = wire::encode_transition(&t).unwrap();
    let ratio = 2.0 * Heightmaps::raw_len(hm.size as u16) as f64 / bytes.len() as f64;
    eprintln!(
        "wire bytes {} for two 224x224 states, compression {ratio:.2}x",
        bytes.len()
    );
    assert!(ratio >= 3.0, "compression {ratio}");
    assert_eq!(wire::decode_transition(&bytes).unwrap(), t);
}
