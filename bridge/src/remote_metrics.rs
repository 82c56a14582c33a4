//! The actor hosts' metrics on the learner host: each actor host's bridge reads its local
//! processes' `/metrics` (loopback) and sends the text over the authenticated link; the
//! learner host's bridge serves them all at `/hosts/metrics`, each sample labelled with its
//! `host` and `process`, so one Prometheus on the learner host sees every host while no host
//! opens a metrics port beyond loopback.
//!
//! Merging texts needs care: the exposition format wants each metric family once, with one
//! `# HELP` and one `# TYPE`, its samples together. So samples are grouped by the family the
//! text declared them under, across hosts and processes.

use std::collections::BTreeMap;
use std::fmt::Write;

/// One family: its HELP and TYPE lines and its samples, labelled.
#[derive(Debug, Default)]
struct Family {
    help: Option<String>,
    kind: Option<String>,
    samples: Vec<String>,
}

/// Escapes a label value as the exposition format wants it.
fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// `sample` with `labels` put first among its labels; `None` for a line that is not a
/// sample (`name{labels} value [timestamp]` or `name value [timestamp]`).
fn relabel(sample: &str, labels: &str) -> Option<String> {
    let name_end = sample.find(|c: char| c == '{' || c.is_whitespace())?;
    let (name, rest) = sample.split_at(name_end);
    if name.is_empty() {
        return None;
    }
    let (existing, after) = match rest.strip_prefix('{') {
        Some(inner) => {
            let close = inner.rfind('}')?;
            (&inner[..close], &inner[close + 1..])
        }
        None => ("", rest),
    };
    // The value, and at most a timestamp after it.
    let mut fields = after.split_whitespace();
    fields.next()?.parse::<f64>().ok()?;
    if fields.next().is_some_and(|t| t.parse::<i64>().is_err()) || fields.next().is_some() {
        return None;
    }
    let sep = if existing.trim().is_empty() { "" } else { "," };
    Some(format!("{name}{{{labels}{sep}{existing}}}{after}"))
}

/// The family a sample named `name` belongs to, given the family declared last: a
/// histogram's or summary's `_bucket`, `_sum` and `_count` samples belong to it.
fn family_of<'a>(name: &'a str, declared: Option<&'a str>) -> &'a str {
    match declared {
        Some(d)
            if name == d
                || ["_bucket", "_sum", "_count"]
                    .iter()
                    .any(|s| name.strip_suffix(s) == Some(d)) =>
        {
            d
        }
        _ => name,
    }
}

/// Merges `(host, process, text)` expositions into one, every sample labelled with its host
/// and process. Lines that are neither comments nor samples are dropped.
pub fn merge<'a>(sources: impl IntoIterator<Item = (&'a str, &'a str, &'a str)>) -> String {
    let mut families: BTreeMap<String, Family> = BTreeMap::new();
    for (host, process, text) in sources {
        let labels = format!("host=\"{}\",process=\"{}\"", escape(host), escape(process));
        let mut declared: Option<String> = None;
        for line in text.lines() {
            let line = line.trim_end();
            if let Some(comment) = line.strip_prefix("# ") {
                let mut parts = comment.splitn(3, ' ');
                let (what, name, body) = (parts.next(), parts.next(), parts.next());
                if let (Some(what @ ("HELP" | "TYPE")), Some(name)) = (what, name) {
                    let f = families.entry(name.to_string()).or_default();
                    let body = body.unwrap_or("").to_string();
                    if what == "HELP" {
                        f.help.get_or_insert(body);
                    } else {
                        f.kind.get_or_insert(body);
                    }
                    declared = Some(name.to_string());
                }
                continue;
            }
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some(labelled) = relabel(line, &labels) else {
                continue;
            };
            let name_end = line
                .find(|c: char| c == '{' || c.is_whitespace())
                .unwrap_or(line.len());
            let family = family_of(&line[..name_end], declared.as_deref()).to_string();
            families.entry(family).or_default().samples.push(labelled);
        }
    }
    let mut out = String::new();
    for (name, f) in families.iter().filter(|(_, f)| !f.samples.is_empty()) {
        if let Some(help) = &f.help {
            let _ = writeln!(out, "# HELP {name} {help}");
        }
        if let Some(kind) = &f.kind {
            let _ = writeln!(out, "# TYPE {name} {kind}");
        }
        for s in &f.samples {
            let _ = writeln!(out, "{s}");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ACTOR: &str = "# HELP opg_actor_actions_total Actions taken.\n\
        # TYPE opg_actor_actions_total counter\n\
        opg_actor_actions_total{actor=\"65536\"} 12\n\
        # HELP opg_actor_step_seconds Step time.\n\
        # TYPE opg_actor_step_seconds histogram\n\
        opg_actor_step_seconds_bucket{le=\"0.5\"} 3\n\
        opg_actor_step_seconds_bucket{le=\"+Inf\"} 4\n\
        opg_actor_step_seconds_sum 1.5\n\
        opg_actor_step_seconds_count 4\n";

    #[test]
    fn each_family_appears_once_with_every_hosts_samples_labelled() {
        let merged = merge([
            ("h1", "actor-0", ACTOR),
            ("h2", "actor-0", ACTOR),
            (
                "h2",
                "bridge",
                "# TYPE opg_bridge_up gauge\nopg_bridge_up 1\n",
            ),
        ]);
        assert_eq!(
            merged
                .matches("# TYPE opg_actor_actions_total counter")
                .count(),
            1
        );
        assert_eq!(
            merged
                .matches("# TYPE opg_actor_step_seconds histogram")
                .count(),
            1
        );
        assert!(merged.contains(
            "opg_actor_actions_total{host=\"h1\",process=\"actor-0\",actor=\"65536\"} 12"
        ));
        assert!(merged.contains("opg_actor_step_seconds_sum{host=\"h2\",process=\"actor-0\"} 1.5"));
        assert!(merged.contains("opg_bridge_up{host=\"h2\",process=\"bridge\"} 1"));
        // The histogram's samples stay under their family, together.
        let at = |s: &str| merged.find(s).unwrap();
        let family = at("# TYPE opg_actor_step_seconds histogram");
        let next_family = at("# TYPE opg_bridge_up");
        let sum = at("opg_actor_step_seconds_count{host=\"h2\"");
        assert!(family < sum && sum < next_family, "{merged}");
    }

    #[test]
    fn odd_lines_and_label_values_do_not_break_the_exposition() {
        let merged = merge([("h\"1", "p", "garbage line without value\n{x} 1\n\nok 2\n")]);
        assert!(
            merged.contains("ok{host=\"h\\\"1\",process=\"p\"} 2"),
            "{merged}"
        );
        assert!(!merged.contains("{x}"));
        assert_eq!(relabel("m{} 1", "a=\"b\""), Some("m{a=\"b\"} 1".into()));
        assert_eq!(relabel("{} 1", "a=\"b\""), None);
        assert_eq!(
            relabel("m 1 1700000000", "a=\"b\""),
            Some("m{a=\"b\"} 1 1700000000".into())
        );
        assert_eq!(relabel("m one", "a=\"b\""), None);
    }
}
