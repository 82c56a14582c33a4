//! The learner host's register of actor hosts: each host name gets an index on its first join
//! and keeps it for the whole run — across its own restarts and the learner host's bridge's
//! — because replay's snapshot and the learner's counts hold actor ids made from it. The
//! register is a small JSON file in the bridge's run directory, replaced atomically.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use opg_ipc::bridge_protocol::valid_host_name;

/// Most actor hosts of one run (indices 1..=MAX_HOSTS; 0 is the learner host).
pub const MAX_HOSTS: usize = 4096;
/// Largest register file read, bytes.
const MAX_FILE_BYTES: u64 = 1 << 20;

/// Host name → index, as saved.
#[derive(Debug)]
pub struct HostRegister {
    path: PathBuf,
    hosts: BTreeMap<String, u16>,
}

impl HostRegister {
    /// Opens the register in `dir` (empty if there is none yet). A file that does not parse
    /// is an error: starting empty would hand its hosts' indices to others.
    pub fn open(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join("hosts.json");
        let hosts = match opg_common::files::read_bounded(&path, MAX_FILE_BYTES) {
            Ok(bytes) => {
                let hosts: BTreeMap<String, u16> = serde_json::from_slice(&bytes)
                    .with_context(|| format!("{} is not a host register", path.display()))?;
                let mut seen = std::collections::BTreeSet::new();
                for (name, &index) in &hosts {
                    anyhow::ensure!(
                        valid_host_name(name) && index >= 1 && seen.insert(index),
                        "{}: host `{name}` with index {index} is not valid (names unique, indices from 1, each once)",
                        path.display()
                    );
                }
                hosts
            }
            Err(opg_common::files::BoundedReadError::Io(e))
                if e.kind() == std::io::ErrorKind::NotFound =>
            {
                BTreeMap::new()
            }
            Err(e) => return Err(anyhow::anyhow!("reading {}: {e}", path.display())),
        };
        Ok(HostRegister { path, hosts })
    }

    /// The index of `host`, assigning (and saving) the next free one on its first join.
    pub fn index_of(&mut self, host: &str) -> anyhow::Result<u16> {
        if let Some(&i) = self.hosts.get(host) {
            return Ok(i);
        }
        anyhow::ensure!(valid_host_name(host), "`{host}` is not a host name");
        anyhow::ensure!(
            self.hosts.len() < MAX_HOSTS,
            "the run already has {MAX_HOSTS} actor hosts"
        );
        let next = self.hosts.values().max().map_or(1, |m| m + 1);
        self.hosts.insert(host.to_string(), next);
        if let Err(e) = self.save() {
            self.hosts.remove(host);
            return Err(e);
        }
        Ok(next)
    }

    /// The index of `host`, if it ever joined.
    pub fn get(&self, host: &str) -> Option<u16> {
        self.hosts.get(host).copied()
    }

    /// The name of the host with `index`.
    pub fn name_of(&self, index: u16) -> Option<&str> {
        self.hosts
            .iter()
            .find(|(_, &i)| i == index)
            .map(|(n, _)| n.as_str())
    }

    fn save(&self) -> anyhow::Result<()> {
        let dir = self.path.parent().context("register folder")?;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let tmp = self.path.with_extension("json.tmp");
        let text = serde_json::to_vec_pretty(&self.hosts).context("encoding the register")?;
        let write = || -> std::io::Result<()> {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&text)?;
            f.sync_all()?;
            std::fs::rename(&tmp, &self.path)?;
            std::fs::File::open(dir)?.sync_all()
        };
        write().with_context(|| format!("saving {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_host_keeps_its_index_across_restarts_of_the_register() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = HostRegister::open(dir.path()).unwrap();
        assert_eq!(r.index_of("a").unwrap(), 1);
        assert_eq!(r.index_of("b").unwrap(), 2);
        assert_eq!(r.index_of("a").unwrap(), 1);
        drop(r);
        let mut r = HostRegister::open(dir.path()).unwrap();
        assert_eq!(r.index_of("b").unwrap(), 2, "saved");
        assert_eq!(r.index_of("c").unwrap(), 3);
        assert_eq!(r.name_of(3), Some("c"));
        assert!(r.index_of("no/slash").is_err());
    }

    #[test]
    fn a_damaged_register_is_an_error_not_a_fresh_start() {
        let dir = tempfile::tempdir().unwrap();
        for bad in ["{", r#"{"a": 0}"#, r#"{"a": 1, "b": 1}"#, r#"{"a/b": 1}"#] {
            std::fs::write(dir.path().join("hosts.json"), bad).unwrap();
            let e = HostRegister::open(dir.path()).unwrap_err();
            assert!(format!("{e:#}").contains("hosts.json"), "{bad}: {e:#}");
        }
    }
}
