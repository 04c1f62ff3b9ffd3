//! `replay` of 50 000, 100 000 and 200 000 random scanpaths, as CSV and as the same rows in JSON
//! lines: the whole command (read the file, parse, check every task, replay, write the JSON lines
//! to a sink). Time per row should stay flat as the rows grow: line numbers are counted in one
//! pass, not from the start of the file for each record. Run with
//! `cargo bench -p cawm-scanpath --bench replay`.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use cawm_core::assets::read_manifest;
use cawm_scanpath::Format;
use cawm_scanpath::cli::{ReplayArgs, replay_command};
use cawm_scanpath::input::write_csv;
use cawm_scanpath::random::random_scanpath;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

const ROWS: [usize; 3] = [50_000, 100_000, 200_000];

fn manifest() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml")
}

/// `rows` random scanpaths (task `i % 20`, seed `i`) written as CSV and as JSON lines in `dir`.
fn inputs(dir: &Path, rows: usize) -> (PathBuf, PathBuf) {
    let tasks = read_manifest(&manifest()).expect("shipped manifest");
    let paths: Vec<_> = (0..rows)
        .map(|i| {
            let task = i % tasks.len();
            random_scanpath(task, tasks[task].target, None, i as u64)
        })
        .collect();
    let csv = dir.join(format!("{rows}.csv"));
    let mut out = io::BufWriter::new(std::fs::File::create(&csv).unwrap());
    write_csv(&mut out, &paths).unwrap();
    out.flush().unwrap();
    let jsonl = dir.join(format!("{rows}.jsonl"));
    let mut out = io::BufWriter::new(std::fs::File::create(&jsonl).unwrap());
    for s in &paths {
        let actions: Vec<_> = s.actions.iter().map(|a| a.index()).collect();
        let (col, row) = (s.start.col(), s.start.row());
        writeln!(
            out,
            "{{\"task\":{},\"start\":[{col},{row}],\"actions\":{actions:?}}}",
            s.task
        )
        .unwrap();
    }
    out.flush().unwrap();
    (csv, jsonl)
}

fn replay(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut g = c.benchmark_group("scanpath_replay");
    g.sample_size(10);
    for rows in ROWS {
        let (csv, jsonl) = inputs(dir.path(), rows);
        g.throughput(Throughput::Elements(rows as u64));
        for (name, input) in [("csv", csv), ("jsonl", jsonl)] {
            let args = ReplayArgs {
                input,
                manifest: manifest(),
                format: Format::Auto,
            };
            g.bench_with_input(BenchmarkId::new(name, rows), &args, |b, args| {
                b.iter(|| replay_command(args, &mut io::sink(), &mut io::sink()).unwrap())
            });
        }
    }
    g.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
