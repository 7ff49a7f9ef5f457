#!/usr/bin/env bash
# Runs every fuzz target for SECONDS (default 300) each, one after the other, from seed corpora
# built out of the committed demo files and tests/fuzz/seeds/. Needs cargo-fuzz and a nightly
# toolchain (`cargo install cargo-fuzz`; `rustup toolchain install nightly`).
# Usage (from anywhere): bash tests/fuzz/run.sh [SECONDS] [TARGET...]
# Crashes land in tests/fuzz/artifacts/TARGET/; the last lines of each log give the executions.
set -euo pipefail
cd "$(dirname "$0")/../.."
secs=${1:-300}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(map scen testset validate)
fz=tests/fuzz
for t in "${targets[@]}"; do
  mkdir -p "$fz/corpus/$t" "$fz/artifacts/$t"
  [ -d "$fz/seeds/$t" ] && cp -n "$fz/seeds/$t"/* "$fz/corpus/$t/" 2>/dev/null || true
done
cp -n maps/*.map "$fz/corpus/map/" 2>/dev/null || true
for s in maps/*.scen; do
  m="maps/$(basename "$s" .scen).map"
  { cat "$m"; printf '\0'; head -n 6 "$s"; } > "$fz/corpus/scen/demo-$(basename "$s")"
  head -n 6 "$s" > "$fz/corpus/scen/demo-only-$(basename "$s")"
done
cargo +nightly fuzz build --fuzz-dir "$fz"
for t in "${targets[@]}"; do
  echo "== $t: ${secs}s"
  cargo +nightly fuzz run --fuzz-dir "$fz" "$t" "$fz/corpus/$t" -- \
    -max_total_time="$secs" -max_len=8192 -timeout=10 -rss_limit_mb=4096 \
    -artifact_prefix="$fz/artifacts/$t/" -print_final_stats=1 2>&1 | tee "$fz/artifacts/$t.log" | grep -E "^#[0-9]+.*(pulse|DONE)|stat::|ERROR|panicked|SUMMARY" || true
done
