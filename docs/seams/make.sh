#!/usr/bin/env bash
# Regenerates docs/seams/: bakes of the project's own rows sample and of the procedural grass onto
# spot, bunny_2k (xatlas) and the demo torus, read at the atlas's own UVs (--charts keep) and at
# chart-aligned coordinates (--charts align, the default), their seam reports and renders.
# Run from the repository root after `cargo build --release`.
set -euo pipefail
G=${GTEX:-target/release/gtex}
D=../shared/data/meshes
OUT=docs/seams
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
# The demo torus (gtex::samples::torus(0.35, 96, 48)) as OBJ.
python3 - "$TMP/torus.obj" <<'PY'
import math, sys
r, rings, sides = 0.35, 96, 48
tiles = max(1.0, round(1 / r))
with open(sys.argv[1], "w") as out:
    for a in range(rings):
        for b in range(sides):
            th, ph = a / rings * 2 * math.pi, b / sides * 2 * math.pi
            c = 1 + r * math.cos(ph)
            out.write(f"v {c * math.cos(th):.17g} {r * math.sin(ph):.17g} {c * math.sin(th):.17g}\n")
    for a in range(rings + 1):
        for b in range(sides + 1):
            out.write(f"vt {a / rings * tiles:.17g} {b / sides:.17g}\n")
    pid = lambda a, b: (a % rings) * sides + b % sides + 1
    tid = lambda a, b: a * (sides + 1) + b + 1
    for a in range(rings):
        for b in range(sides):
            for tri in (((a, b), (a, b + 1), (a + 1, b)), ((a + 1, b), (a, b + 1), (a + 1, b + 1))):
                out.write("f " + " ".join(f"{pid(*x)}/{tid(*x)}" for x in tri) + "\n")
PY
# mesh name, views (azimuth,elevation), up axis
for spec in "spot.obj:spot:0,15 300,35:y" "bunny_2k.ply:bunny_2k:30,20 200,20:y" "$TMP/torus.obj:torus:0,35 90,60:y"; do
  IFS=: read -r mesh name views up <<<"$spec"
  [[ $mesh == /* ]] || mesh=$D/$mesh
  for tex in rows grass_texture; do
    for charts in keep align; do
      ply=$TMP/${name}_${tex}_$charts.ply
      "$G" bake --texture samples/$tex.gtex.exr --mesh "$mesh" -o "$ply" --charts $charts --seams --json -q |
        python3 -c 'import json, sys; d = json.load(sys.stdin)
keys = ("gaussians", "texels_covered", "resolution", "effective_texel_size", "charts", "seams")
json.dump({k: d.get(k) for k in keys}, sys.stdout, indent=1, sort_keys=True)' > "$OUT/${name}_${tex}_$charts.json"
      k=0
      for v in $views; do
        k=$((k + 1))
        "$G" render "$ply" -o "$OUT/${name}_${tex}_${charts}_$k.png" --camera orbit:$v --up $up --width 320 -q
      done
    done
  done
done
