//! The documents a reader follows: every "SPEC section N" or "SPEC section N.M" in the
//! code, the tests and the documents names a section `docs/spec.md` has, and every
//! relative link in a Markdown file leads to a file (and a heading) that exists.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The files a reader reads: sources, manifests, scripts and documents, outside build
/// output and fuzzing corpora.
fn readable_files(dir: &Path, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            if !matches!(
                name.as_str(),
                "target" | ".git" | "corpus" | "artifacts" | "results" | "node_modules"
            ) {
                readable_files(&path, found);
            }
        } else if [
            ".rs", ".md", ".sh", ".toml", ".proto", ".yml", ".yaml", ".json5", "run",
        ]
        .iter()
        .any(|ext| name.ends_with(ext))
        {
            found.push(path);
        }
    }
}

/// The section numbers `spec.md`'s headings give: `## 3. Title` is "3", `### 3.1 Title`
/// is "3.1".
fn spec_sections(spec: &str) -> BTreeSet<String> {
    spec.lines()
        .filter(|line| line.starts_with("## ") || line.starts_with("### "))
        .filter_map(|line| {
            let number = line
                .trim_start_matches('#')
                .trim_start()
                .split(' ')
                .next()?;
            let number = number.trim_end_matches('.');
            (!number.is_empty() && number.split('.').all(|p| p.parse::<u32>().is_ok()))
                .then(|| number.to_owned())
        })
        .collect()
}

/// Every "SPEC section N[.M]" in `text`, and every "SPEC" followed by a number without
/// the word "section" (which this project does not write), as `Err`.
fn citations(text: &str) -> Vec<Result<String, String>> {
    let mut found = Vec::new();
    for (at, _) in text.match_indices("SPEC") {
        let rest = &text[at + 4..];
        let (cited, rest) = match rest.strip_prefix(" section ") {
            Some(rest) => (true, rest),
            None => match rest.strip_prefix(' ') {
                Some(rest) => (false, rest),
                None => continue,
            },
        };
        let number: String = rest
            .chars()
            .take_while(|c| c.is_ascii_digit() || *c == '.')
            .collect();
        let number = number.trim_end_matches('.').to_owned();
        if number.is_empty() {
            continue;
        }
        found.push(if cited { Ok(number) } else { Err(number) });
    }
    found
}

#[test]
fn every_cited_spec_section_exists() {
    let root = repo_root();
    let spec = std::fs::read_to_string(root.join("docs/spec.md")).expect("docs/spec.md");
    let sections = spec_sections(&spec);
    for must in [
        "1", "2", "3", "3.1", "3.2", "3.3", "3.4", "4", "5", "6", "7", "8",
    ] {
        assert!(
            sections.contains(must),
            "docs/spec.md has no section {must}"
        );
    }
    let mut files = Vec::new();
    readable_files(&root, &mut files);
    let mut cited = 0;
    let mut problems = Vec::new();
    for path in files {
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let shown = path
            .strip_prefix(&root)
            .unwrap_or(&path)
            .display()
            .to_string();
        if shown == "tests/tests/suite/documents.rs" {
            continue;
        }
        if shown != "CHANGELOG.md" && text.contains("SPEC.md") {
            problems.push(format!(
                "{shown}: names SPEC.md, which is not in the repository"
            ));
        }
        for citation in citations(&text) {
            match citation {
                Ok(number) if sections.contains(&number) => cited += 1,
                Ok(number) => problems.push(format!(
                    "{shown}: SPEC section {number} is not a section of docs/spec.md"
                )),
                Err(number) => problems.push(format!(
                    "{shown}: \"SPEC {number}\": write \"SPEC section {number}\""
                )),
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert!(
        cited >= 50,
        "only {cited} citations found: is the scan reading the tree?"
    );
}

#[test]
fn the_scan_reads_citations_as_written() {
    let text = "as SPEC section 3.3 says; SPEC section 5, and SPEC 8.2. Not SPECIAL 4.";
    assert_eq!(
        citations(text),
        [
            Ok("3.3".to_owned()),
            Ok("5".to_owned()),
            Err("8.2".to_owned())
        ]
    );
    let sections = spec_sections("# Title\n## 1. One\n### 1.2 Sub\n## Not numbered\n");
    assert_eq!(sections.into_iter().collect::<Vec<_>>(), ["1", "1.2"]);
}

/// GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

fn anchors(markdown: &str) -> BTreeSet<String> {
    let mut in_code = false;
    let mut found = BTreeSet::new();
    for line in markdown.lines() {
        if line.starts_with("```") {
            in_code = !in_code;
        } else if !in_code && line.starts_with('#') {
            found.insert(anchor(line.trim_start_matches('#')));
        }
    }
    found
}

/// The targets of `[text](target)` links outside code blocks and code spans.
fn link_targets(markdown: &str) -> Vec<String> {
    let mut in_code = false;
    let mut targets = Vec::new();
    for line in markdown.lines() {
        if line.starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        // Code spans hold examples, not links.
        let prose: String = line.split('`').step_by(2).collect::<Vec<_>>().join(" ");
        for (at, _) in prose.match_indices("](") {
            let rest = &prose[at + 2..];
            if let Some(end) = rest.find(')') {
                targets.push(rest[..end].trim().to_owned());
            }
        }
    }
    targets
}

#[test]
fn every_relative_link_in_the_documents_leads_somewhere() {
    let root = repo_root();
    let mut files = Vec::new();
    readable_files(&root, &mut files);
    let mut checked = 0;
    let mut broken = Vec::new();
    for path in files
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
    {
        let Ok(text) = std::fs::read_to_string(path) else {
            continue;
        };
        let shown = path
            .strip_prefix(&root)
            .unwrap_or(path)
            .display()
            .to_string();
        for target in link_targets(&text) {
            if target.contains("://") || target.starts_with("mailto:") || target.is_empty() {
                continue;
            }
            let (file, fragment) = match target.split_once('#') {
                Some((file, fragment)) => (file, Some(fragment)),
                None => (target.as_str(), None),
            };
            let linked = if file.is_empty() {
                path.clone()
            } else {
                path.parent().unwrap_or(&root).join(file)
            };
            checked += 1;
            if !linked.exists() {
                broken.push(format!("{shown}: ({target}): no such file"));
                continue;
            }
            if let Some(fragment) = fragment {
                let Ok(linked_text) = std::fs::read_to_string(&linked) else {
                    continue;
                };
                if linked.extension().is_some_and(|e| e == "md")
                    && !anchors(&linked_text).contains(fragment)
                {
                    broken.push(format!("{shown}: ({target}): no such heading"));
                }
            }
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
    assert!(
        checked >= 30,
        "only {checked} links checked: is the scan reading the tree?"
    );
}

#[test]
fn anchors_and_links_are_read_as_github_does() {
    assert_eq!(
        anchor(" 2.3 The shipped US-state table"),
        "23-the-shipped-us-state-table"
    );
    assert_eq!(anchor(" `serve` flags"), "serve-flags");
    let text = "See [a](x.md#b) and `[not](y.md)`.\n```\n[no](z.md)\n```\n[c](d.md)";
    assert_eq!(link_targets(text), ["x.md#b", "d.md"]);
}
