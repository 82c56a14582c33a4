//! The departures list (`opg_common::departures`) against the three places that state it: the
//! embedded default profile, `configs/paper.toml` and the README's departures table.

use std::path::PathBuf;

use opg_common::config::{Config, DEFAULT_CONFIG_TOML};
use opg_common::departures::{mismatches, value_at, Profile, DEPARTURES};

fn repo_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(name)
}

fn read(name: &str) -> String {
    let path = repo_file(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn listed(wrong: &[opg_common::departures::Mismatch]) -> String {
    wrong
        .iter()
        .map(|m| m.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}

#[test]
fn every_key_resolves_in_the_config_with_the_listed_type() {
    let c = Config::default();
    for d in DEPARTURES {
        let found = value_at(&c, d.key).unwrap_or_else(|| panic!("{} is not a config key", d.key));
        for (side, v) in [("default", d.default_value()), ("paper", d.paper_value())] {
            assert_eq!(
                std::mem::discriminant(&found),
                std::mem::discriminant(&v),
                "{}: the {side} literal {v} is not of the config's type ({found})",
                d.key
            );
        }
        // The schema accepts the key with the paper's value on its own (deny_unknown_fields
        // would name a key that is not one).
        let (section, leaf) = d.key.rsplit_once('.').expect("a dotted key");
        let text = format!("[{section}]\n{leaf} = {}\n", d.paper);
        let c = Config::from_toml_str(&text, d.key).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(value_at(&c, d.key), Some(d.paper_value()), "{}", d.key);
    }
}

#[test]
fn the_default_profile_holds_every_listed_default() {
    for (origin, c) in [
        ("Config::default()", Config::default()),
        (
            "configs/default.toml (embedded)",
            Config::embedded_default(),
        ),
        (
            "configs/default.toml (on disk)",
            Config::from_file(&repo_file("configs/default.toml")).unwrap(),
        ),
    ] {
        let wrong = mismatches(&c, Profile::Default);
        assert!(wrong.is_empty(), "{origin}: {}", listed(&wrong));
    }
    assert_eq!(read("configs/default.toml"), DEFAULT_CONFIG_TOML);
}

#[test]
fn paper_toml_sets_every_departure_to_the_papers_value() {
    let c = Config::from_file(&repo_file("configs/paper.toml")).unwrap_or_else(|e| panic!("{e:#}"));
    let wrong = mismatches(&c, Profile::Paper);
    assert!(
        wrong.is_empty(),
        "configs/paper.toml departs from the paper: {}",
        listed(&wrong)
    );
}

/// `text` with the value of `key` (which must be written out once, in its own section)
/// replaced by `value`; the line's comment stays.
fn with_value(text: &str, key: &str, value: &str) -> String {
    let (section, leaf) = key.rsplit_once('.').expect("a dotted key");
    let mut current = String::new();
    let mut replaced = 0;
    let lines: Vec<String> = text
        .lines()
        .map(|line| {
            let code = strip_comment(line).trim();
            if let Some(header) = code.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
                current = header.trim().to_string();
                return line.to_string();
            }
            let Some((name, _)) = code.split_once('=') else {
                return line.to_string();
            };
            if current != section || name.trim() != leaf {
                return line.to_string();
            }
            replaced += 1;
            let comment = &line[strip_comment(line).len()..];
            format!("{leaf} = {value}  {comment}")
        })
        .collect();
    assert_eq!(
        replaced, 1,
        "configs/paper.toml must state {key} once, in [{section}]"
    );
    lines.join("\n") + "\n"
}

/// The part of a TOML line before its comment (a `#` outside a basic string).
fn strip_comment(line: &str) -> &str {
    let mut in_string = false;
    for (i, ch) in line.char_indices() {
        match ch {
            '"' => in_string = !in_string,
            '#' if !in_string => return &line[..i],
            _ => {}
        }
    }
    line
}

#[test]
fn the_paper_check_names_each_key_moved_off_the_papers_value() {
    let paper = read("configs/paper.toml");
    for d in DEPARTURES {
        let text = with_value(&paper, d.key, d.default);
        let c = Config::from_toml_str(&text, d.key).unwrap_or_else(|e| panic!("{e:#}"));
        let wrong = mismatches(&c, Profile::Paper);
        assert_eq!(
            wrong.iter().map(|m| m.key).collect::<Vec<_>>(),
            [d.key],
            "{}",
            listed(&wrong)
        );
        assert_eq!(wrong[0].found, Some(d.default_value()), "{}", d.key);
        assert!(wrong[0].to_string().starts_with(d.key), "{}", wrong[0]);
    }
}

/// The README's departures table, header `| key | default | paper | why |`: one
/// (key, default, paper) per row, the key's backticks stripped.
fn readme_rows(readme: &str) -> Vec<(String, String, String)> {
    let mut lines = readme
        .lines()
        .skip_while(|l| !l.starts_with("| key | default |"));
    let header = lines
        .next()
        .expect("README.md has no `| key | default |` table");
    assert_eq!(header, "| key | default | paper | why |");
    lines
        .take_while(|l| l.starts_with('|'))
        .filter(|l| !l.starts_with("|---"))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            assert!(cells.len() >= 4, "README departures table: short row {l:?}");
            let key = cells[0];
            assert!(
                key.starts_with('`') && key.ends_with('`') && key.len() > 2,
                "README departures table: the first cell {key:?} is not a `key`"
            );
            let key = key.trim_matches('`').to_string();
            (key, cells[1].to_string(), cells[2].to_string())
        })
        .collect()
}

/// A README cell as a TOML value: a literal if it parses as one, else a string (the table
/// writes strings in backticks without quotes).
fn cell_value(cell: &str) -> toml::Value {
    let cell = cell.trim_matches('`');
    format!("v = {cell}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(cell.to_string()))
}

/// Equal values, numbers by value (the table may write the float 0.0 as 0).
fn same(a: &toml::Value, b: &toml::Value) -> bool {
    let number = |v: &toml::Value| match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(x) => Some(*x),
        _ => None,
    };
    match (number(a), number(b)) {
        (Some(x), Some(y)) => x == y,
        _ => a == b,
    }
}

#[test]
fn readme_departures_table_agrees_with_the_list() {
    let rows = readme_rows(&read("README.md"));
    for d in DEPARTURES {
        let (_, default, paper) = rows
            .iter()
            .find(|(k, _, _)| k == d.key)
            .unwrap_or_else(|| panic!("README departures table lacks `{}`", d.key));
        for (side, cell, listed) in [("default", default, d.default), ("paper", paper, d.paper)] {
            assert!(
                same(&cell_value(cell), &cell_value(listed)),
                "README departures table: `{}` {side} {cell}, the list says {listed}",
                d.key
            );
        }
    }
    for (key, _, _) in &rows {
        assert!(
            DEPARTURES.iter().any(|d| d.key == key),
            "README departures table lists `{key}`, which common/src/departures.rs does not"
        );
    }
    assert_eq!(
        rows.len(),
        DEPARTURES.len(),
        "a key twice in the README table"
    );
}
