#!/usr/bin/env bash
# The cross-CPU table of docs/reproducibility.md: `python -m ocean_bench.numerics_check` natively and
# under emulated Intel and AMD CPUs (Debian's qemu-user), for the portable path (every component) and
# for MKL's products under two of its branches (the candidates it was chosen over). Prints Markdown.
# Usage: bash scripts/cross_cpu_table.sh [CPU_MODEL ...]   (default: the test's models and two more)
set -euo pipefail
cd "$(dirname "$0")/.."
py="$(python -c 'import sys; print(sys.executable)')"
command -v qemu-x86_64 > /dev/null || { echo "qemu-x86_64 is missing (apt-get install qemu-user)" >&2; exit 2; }
models=("$@")
[ ${#models[@]} -gt 0 ] || models=(Skylake-Client Haswell-v4 Cascadelake-Server EPYC-Rome EPYC-Milan)
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
run() {  # name cpu args...
    local name="$1" cpu="$2"
    shift 2
    if [ "$cpu" = native ]; then
        OMP_NUM_THREADS=1 "$py" -m ocean_bench.numerics_check "$@" > "$tmp/$name-$cpu.json"
    else
        OMP_NUM_THREADS=1 qemu-x86_64 -cpu "$cpu" "$py" -m ocean_bench.numerics_check "$@" \
            > "$tmp/$name-$cpu.json" 2> /dev/null
    fi
}
cpus=(native "${models[@]}")
for cpu in "${cpus[@]}"; do
    run portable "$cpu" &
    run mkl-avx2 "$cpu" --set MKL_CBWR=AVX2 --mkl-products --only products &
    run mkl-compatible "$cpu" --set MKL_CBWR=COMPATIBLE --mkl-products --only products &
    wait
done
"$py" - "$tmp" "${cpus[@]}" <<'EOF'
import json, sys
from pathlib import Path

tmp, cpus = Path(sys.argv[1]), sys.argv[2:]
read = lambda name, cpu: json.loads((tmp / f"{name}-{cpu}.json").read_text())
print("| component | " + " | ".join(c if c != "native" else "this CPU (native)" for c in cpus) + " |")
print("|---|" + "---|" * len(cpus))
names = list(read("portable", "native")["components"])
for name in names:
    print(f"| {name} (portable-v2) | " + " | ".join(read("portable", c)["components"][name] for c in cpus) + " |")
for cand in ("mkl-avx2", "mkl-compatible"):
    print(f"| products, {cand} | " + " | ".join(read(cand, c)["components"]["products"] for c in cpus) + " |")
print("| AVX-512 seen | " + " | ".join(str(read("portable", c)["avx512f"]).lower() for c in cpus) + " |")
EOF
