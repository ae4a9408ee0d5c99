#!/usr/bin/env bash
# Datagen throughput at the paper's training setting (64x64, 4 objects, Panda hidden).
# Usage: benchmarks/sim/datagen_rate.sh [EPISODES] [WORKERS]   -> benchmarks/sim/results/datagen_rate.json
set -euo pipefail
cd "$(dirname "$0")/../.."
source env.sh
episodes=${1:-300}
workers=${2:-$(nproc)}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
ros2 run nerfdyn_sim datagen --out "$out/set" --objects 4 --episodes "$episodes" --seed 1000 \
  --width 64 --height 64 --workers "$workers" --quiet
mkdir -p benchmarks/sim/results
python - "$out/set/datagen_00000.json" benchmarks/sim/results/datagen_rate.json "$(du -sb "$out/set" | cut -f1)" <<'PY'
import json, os, platform, sys
s = json.load(open(sys.argv[1]))
s['machine'].update({'cpu_count': os.cpu_count(), 'processor': platform.processor() or platform.machine(),
                     'python': platform.python_version()})
s['bytes_on_disk'] = int(sys.argv[3])
s['command'] = 'benchmarks/sim/datagen_rate.sh ' + str(s['config']['episodes']) + ' ' + str(s['config']['workers'])
s['config']['out'] = '<tmp>'
json.dump(s, open(sys.argv[2], 'w'), indent=2)
print(json.dumps({k: s[k] for k in ('episodes', 'frames', 'mean_frames_per_episode', 'seconds', 'episodes_per_minute', 'bytes_on_disk')}))
PY
