//! "Hosts" on one machine for the multi-host tests: a network namespace per host, each actor
//! host joined to the learner host by a veth pair of its own (a star), optionally with
//! `tc netem` delay and loss on both ends. Traffic stays inside namespaces the test made;
//! everything is removed when the [`Network`] is dropped. Where namespaces cannot be made
//! (no root, no `ip`), [`Network::star`] says why and the caller falls back to loopback.

use std::process::Command;

/// A star of network namespaces: host 0 is the learner host, hosts 1.. the actor hosts.
#[derive(Debug)]
pub struct Network {
    names: Vec<String>,
    /// (namespace, device) of both ends of every link.
    links: Vec<(String, String)>,
}

/// Runs `ip` (or `tc`) with `args`; the error says what failed.
fn run(program: &str, args: &[&str]) -> Result<(), String> {
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| format!("{program}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`{program} {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Network {
    /// Makes the learner host's namespace and `actor_hosts` more, actor host i reaching the
    /// learner host at `10.77.i.1` from `10.77.i.2`.
    pub fn star(tag: &str, actor_hosts: usize) -> Result<Network, String> {
        let mut net = Network {
            names: Vec::new(),
            links: Vec::new(),
        };
        let learner = format!("{tag}l");
        run("ip", &["netns", "add", &learner])?;
        net.names.push(learner.clone());
        run("ip", &["-n", &learner, "link", "set", "lo", "up"])?;
        for i in 1..=actor_hosts {
            let ns = format!("{tag}a{i}");
            run("ip", &["netns", "add", &ns])?;
            net.names.push(ns.clone());
            let (here, there) = (format!("{tag}v{i}l"), format!("{tag}v{i}a"));
            run(
                "ip",
                &[
                    "link", "add", &here, "netns", &learner, "type", "veth", "peer", "name",
                    &there, "netns", &ns,
                ],
            )?;
            for (space, dev, addr) in [
                (&learner, &here, format!("10.77.{i}.1/24")),
                (&ns, &there, format!("10.77.{i}.2/24")),
            ] {
                run("ip", &["-n", space, "addr", "add", &addr, "dev", dev])?;
                run("ip", &["-n", space, "link", "set", dev, "up"])?;
                net.links.push((space.to_string(), dev.to_string()));
            }
            run("ip", &["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(net)
    }

    /// Shapes both ends of every link with `tc netem` (e.g. `delay 5ms loss 0.5%`). Fails
    /// where the kernel has no netem (the links stay as they are).
    pub fn shape(&self, netem: &str) -> Result<(), String> {
        for (space, dev) in &self.links {
            let mut args = vec!["-n", space, "qdisc", "add", "dev", dev, "root", "netem"];
            args.extend(netem.split_whitespace());
            run("tc", &args)?;
        }
        Ok(())
    }

    /// The namespace of host `i` (0: the learner host).
    pub fn namespace(&self, i: usize) -> &str {
        &self.names[i]
    }

    /// The learner host's address as actor host `i` reaches it.
    pub fn learner_address(i: usize) -> String {
        format!("10.77.{i}.1")
    }

    /// The command prefix that runs a program inside host `i`'s namespace.
    pub fn prefix(&self, i: usize) -> Vec<String> {
        vec![
            "ip".into(),
            "netns".into(),
            "exec".into(),
            self.names[i].clone(),
        ]
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        // Deleting a namespace removes its end of each veth pair, and with it the pair.
        for ns in self.names.iter().rev() {
            let _ = run("ip", &["netns", "delete", ns]);
        }
    }
}
