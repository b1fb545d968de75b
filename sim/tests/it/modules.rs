//! The crate's modules depend on each other without circles (production code: a module's test
//! code, `#[cfg(test)] mod tests { .. }` or a `tests.rs` file, may use the env to build rooms).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Top-level module -> the top-level modules its production code names as `crate::x`.
fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    let mut dirs = vec![src.clone()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                if path.file_name().unwrap() != "bin" {
                    dirs.push(path);
                }
            } else if path.extension().is_some_and(|e| e == "rs") && path.file_name().unwrap() != "tests.rs" {
                files.push(path);
            }
        }
    }
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for path in files {
        let rel = path.strip_prefix(&src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_str().unwrap();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let code: String = text.lines().map(|l| l.split("//").next().unwrap()).collect::<Vec<_>>().join("\n");
        let code = match code.find("#[cfg(test)]\nmod tests {") {
            Some(i) => &code[..i],
            None => &code[..],
        };
        let deps = graph.entry(module.clone()).or_default();
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            rest = &rest[i + "crate::".len()..];
            let names: Vec<&str> = if let Some(group) = rest.strip_prefix('{') {
                // `crate::{a, b::c}`: the first segment of each path.
                let group = &group[..group.find('}').unwrap()];
                group.split(',').map(|p| p.trim().split("::").next().unwrap()).collect()
            } else {
                vec![rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).next().unwrap()]
            };
            deps.extend(names.into_iter().filter(|n| !n.is_empty() && *n != module).map(str::to_string));
        }
    }
    // Only edges to the crate's modules (not `crate::load_map_source` and the like).
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for deps in graph.values_mut() {
        deps.retain(|d| modules.contains(d));
    }
    graph
}

/// The modules left on or behind a circle (none for an acyclic graph): Kahn's algorithm.
fn on_circles(graph: &BTreeMap<String, BTreeSet<String>>) -> BTreeMap<String, BTreeSet<String>> {
    let mut left = graph.clone();
    while let Some(leaf) = left.iter().find(|(_, deps)| deps.is_empty()).map(|(m, _)| m.clone()) {
        left.remove(&leaf);
        for deps in left.values_mut() {
            deps.remove(&leaf);
        }
    }
    left
}

#[test]
fn the_modules_depend_on_each_other_without_circles() {
    let graph = module_graph();
    for module in ["env", "explore", "follow", "plan", "occupancy", "reward"] {
        assert!(graph.contains_key(module), "{module} not found in {graph:?}");
    }
    // The env uses the follower and the planner, the explorers the env.
    assert!(graph["env"].contains("follow") && graph["env"].contains("plan"), "{graph:?}");
    assert!(graph["explore"].contains("env"), "{graph:?}");
    let left = on_circles(&graph);
    assert!(left.is_empty(), "modules on a circle: {left:?} (graph {graph:?})");
    // The check itself finds a circle.
    let mut circular = graph.clone();
    circular.get_mut("follow").unwrap().insert("env".into());
    assert!(on_circles(&circular).contains_key("env"));
}
