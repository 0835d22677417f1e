//! The house's rule (ARCHITECTURE.md, "The house"): the library's folders are layered, and
//! a module imports only from its own folder's or a lower one's. Read from the source: every
//! `crate::<module>` a file names outside comments and before its test module.

use std::path::Path;

use shoal_test_support::root;

/// The rooms from the ground up; a top-level module's room is its place here.
const ROOMS: [&[&str]; 8] = [
    &["check", "exit", "features"],
    &["world"],
    &["model"],
    &["config"],
    &["wire"],
    &["output"],
    &["run"],
    &["sweep"],
];

fn room_of(module: &str) -> Option<usize> {
    ROOMS.iter().position(|r| r.contains(&module))
}

/// Every `.rs` file under `dir`.
fn sources(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            sources(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The top-level modules `text` names as `crate::<module>`, with their lines, skipping
/// comments and everything from the first `#[cfg(test)]` on.
fn imports(text: &str) -> Vec<(usize, String)> {
    let mut found = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let code = line.trim_start();
        if code.starts_with("#[cfg(test)]") {
            break;
        }
        if code.starts_with("//") {
            continue;
        }
        let code = code.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let name: String = rest
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            found.push((n + 1, name));
        }
    }
    found
}

#[test]
fn every_module_imports_only_from_its_own_room_or_a_lower_one() {
    let src = root().join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let mut wrong = Vec::new();
    let mut seen = 0;
    for f in &files {
        let rel = f.strip_prefix(&src).unwrap();
        let top = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let top = top.trim_end_matches(".rs");
        let Some(own) = room_of(top) else {
            assert_eq!(
                top,
                "lib",
                "{}: a module in no room of ROOMS",
                rel.display()
            );
            continue;
        };
        for (line, name) in imports(&std::fs::read_to_string(f).unwrap()) {
            seen += 1;
            // The crate root's own items (Vec3, Mat6, …) are the ground.
            let there = room_of(&name).unwrap_or(0);
            if there > own {
                wrong.push(format!(
                    "src/{}:{line}: `{top}` (room {own}) imports crate::{name} (room {there})",
                    rel.display()
                ));
            }
        }
    }
    assert!(
        seen > 300,
        "only {seen} imports read: is the source where it was?"
    );
    assert!(
        wrong.is_empty(),
        "imports that run up:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_rule_reads_what_it_should() {
    let text = "use crate::run::Run; // crate::sweep in a comment\n/// crate::sweep in docs\nlet x = crate::model::agent::X;\n#[cfg(test)]\nuse crate::sweep;";
    assert_eq!(
        imports(text),
        vec![(1, "run".to_string()), (3, "model".to_string())]
    );
    assert_eq!(room_of("world"), Some(1));
    assert_eq!(room_of("sweep"), Some(7));
}
