//! The docs' checkable claims hold for the repository they describe: the toolchain the README
//! asks for is the one Cargo.toml requires, and every repository path the README and docs/
//! cite (in backticks or as a link) exists and lies inside the repository, so that a figure's
//! raw output, a contract or a tool named there can be found by whoever clones it.

use std::path::Path;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn read(path: &str) -> String {
    std::fs::read_to_string(Path::new(ROOT).join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn the_readme_asks_for_the_rust_version_cargo_toml_requires() {
    let manifest = read("Cargo.toml");
    let required = manifest
        .lines()
        .find_map(|l| l.strip_prefix("rust-version = \""))
        .and_then(|v| v.strip_suffix('"'))
        .expect("a workspace rust-version in Cargo.toml");
    let readme = read("README.md");
    let asked = readme
        .split("Rust toolchain (")
        .nth(1)
        .and_then(|rest| rest.split(" or newer)").next())
        .expect("the README names the toolchain it needs");
    assert_eq!(asked, required);
}

/// Repository paths cited in `text`: inline code spans and link targets outside fenced code
/// blocks that start with a top-level folder of the repository (wildcards and placeholders
/// such as `seedS` or `NAME` are left out, since they name a family of files).
fn cited_paths(text: &str) -> Vec<String> {
    const TOP: [&str; 9] = [
        "docs/", "common/", "learner/", "actor/", "proto/", "deploy/", "tools/", "tests/", "src/",
    ];
    let mut prose = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            prose.push_str(line);
            prose.push('\n');
        }
    }
    let code_spans = prose.split('`').skip(1).step_by(2);
    let link_targets = prose
        .split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next());
    let mut paths = Vec::new();
    for token in code_spans
        .chain(link_targets)
        .flat_map(|t| t.split_whitespace())
    {
        let p = token.trim_end_matches([',', '.', ';', ':']);
        if !TOP.iter().any(|t| p.starts_with(t)) {
            continue;
        }
        let placeholder = p.contains(['*', '{', '<', '[', '$'])
            || ["seedS", "NAME", "RUN", "FILE"]
                .iter()
                .any(|w| p.contains(w));
        if !placeholder {
            paths.push(p.to_owned());
        }
    }
    paths
}

#[test]
fn every_path_the_docs_cite_exists() {
    let mut docs = vec!["README.md".to_owned(), "deploy/README.md".to_owned()];
    for entry in std::fs::read_dir(Path::new(ROOT).join("docs")).expect("docs/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "md") {
            docs.push(format!(
                "docs/{}",
                path.file_name().expect("name").to_string_lossy()
            ));
        }
    }
    let mut checked = 0;
    for doc in &docs {
        let text = read(doc);
        assert!(
            !text.contains("../shared"),
            "{doc} cites a folder outside the repository"
        );
        for cited in cited_paths(&text) {
            // A path may be cited with a `:line` or `#anchor` suffix.
            let path = cited.split(['#']).next().unwrap_or(&cited);
            let path = path.split(':').next().unwrap_or(path);
            assert!(
                Path::new(ROOT).join(path).exists(),
                "{doc} cites {cited}, which is not in the repository"
            );
            checked += 1;
        }
    }
    assert!(
        checked > 30,
        "only {checked} cited paths found: the scan is broken"
    );
}

/// The markdown files' generated results blocks agree with the kept data they are generated
/// from: `stride results readme --check` on README.md and docs/*.md regenerates every
/// `<!-- results table: ARGS -->` block from the files under docs/results/ and fails, naming
/// the block, where the committed table differs; each `<!-- results plot: ARGS -->` block's
/// plot must draw from its data and embed an image the plot writes (no image bytes are
/// compared).
#[test]
fn the_generated_results_blocks_agree_with_their_kept_data() {
    let mut files = vec!["README.md".to_owned()];
    for entry in std::fs::read_dir(Path::new(ROOT).join("docs")).expect("docs/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "md") {
            files.push(format!(
                "docs/{}",
                path.file_name().expect("name").to_string_lossy()
            ));
        }
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_stride"))
        .args(["results", "readme", "--check"])
        .args(&files)
        .current_dir(ROOT)
        .output()
        .expect("running stride results readme --check");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the generated results blocks are out of date (run `stride results readme` on the \
         file named):\n{stderr}\n{stdout}"
    );
    let tables: usize = stdout
        .lines()
        .filter_map(|l| l.split("checked ").nth(1))
        .filter_map(|rest| rest.split(' ').next()?.parse::<usize>().ok())
        .sum();
    assert!(
        tables >= 1,
        "no results table block found: the scan is broken\n{stdout}"
    );
}
