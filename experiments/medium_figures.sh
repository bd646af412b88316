#!/usr/bin/env bash
# The medium preset's figures and router numbers (docs/results "Medium preset", issue 18), from the
# run folders of `reproduce --preset medium` in OUT into DEST, one `sacmoe` command each:
#   curves-track1.png / curves-walker2d.png   learning curves of the P2 cells (plot: mean and
#                                             95% CI over seeds)
#   fig1-track1-LMH.png                       Figure 1: SAC-Sw against SAC-MoE (C), same episode
#   curves-walker2d-p1.png                    P1 on Walker2d: SAC and SAC-MoE with C and A
#   fig6-track1/, fig6-walker2d/(-C/)         Figure 6: analyze on every SAC-MoE seed
#                                             (specialisation.csv: JS divergence, mutual
#                                             information, mean ± 95% CI)
#   fig5-walker2d-*.png                       Figure 5: torso-angle traces of SAC-UPTrue,
#                                             SAC-MoE and a SAC trained on {1.0} only
# A figure whose runs are not finished yet is skipped with a note; rerun when they are.
#   OUT=~/.cache/sacmoe/experiments/medium/out DEST=docs/results/medium experiments/medium_figures.sh
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SACMOE=${SACMOE:-$root/sacmoe}
OUT=${OUT:?set OUT to the --out folder of reproduce --preset medium}
DEST=${DEST:-$root/docs/results/medium}
OUT_T3=${OUT_T3:-$OUT}
mkdir -p "$DEST"

# Every seed_* folder of each cell in $@ (under $1) finished, and at least one.
finished() {
    local runs=$1; shift
    local cell
    for cell in "$@"; do
        compgen -G "$runs/runs/$cell/seed_*/finished.json" > /dev/null || return 1
        local s
        for s in "$runs/runs/$cell"/seed_*; do [[ -f $s/finished.json ]] || return 1; done
    done
}
seeds() { ls -d "$1/runs/$2"/seed_* | sort; }
# Figure 6 over every seed of cell $2 (under $1): analyze --run each, on contexts $3, $4 episodes, into $5.
analyze_seeds() {
    local args=() s
    for s in $(seeds "$1" "$2"); do args+=(--run "$s"); done
    "$SACMOE" analyze "${args[@]}" --contexts "$3" --episodes "$4" --out "$5"
}
skip() { echo "medium_figures: skipped $1 (runs not finished: $2)" >&2; }

# Track 1 (Tables 1 and 2).
trio=(sac-C sac-uptrue-C sac-moe-C)
if finished "$OUT" "${trio[@]}"; then
    "$SACMOE" plot "${trio[@]/#/$OUT/runs/}" --out "$DEST/curves-track1.png"
    analyze_seeds "$OUT" sac-moe-C track1-eval:LMH 20 "$DEST/fig6-track1"
else
    skip "the Track 1 curves and Figure 6" "${trio[*]}"
fi
if finished "$OUT" sac-sw sac-moe-C; then
    # Episode 1: episode 0 is one of the 12% of {L, M, H} episodes in which SAC-MoE's seed 0
    # crashes too (SAC-Sw crashes in episodes 0-8 alike); FIG1_EPISODE picks another.
    "$SACMOE" render --contexts track1-eval:LMH --episode "${FIG1_EPISODE:-1}" --policy "$OUT/runs/sac-sw/seed_0" \
        --policy "$OUT/runs/sac-moe-C/seed_0" --out "$DEST/fig1-track1-LMH.png"
else
    skip "Figure 1" "sac-sw sac-moe-C"
fi

# Walker2d (Table 3).
walkers=(sac-A sac-uptrue-A sac-moe-A)
if finished "$OUT_T3" "${walkers[@]}"; then
    "$SACMOE" plot "${walkers[@]/#/$OUT_T3/runs/}" --out "$DEST/curves-walker2d.png"
    analyze_seeds "$OUT_T3" sac-moe-A walker-eval:0.1,1.0 10 "$DEST/fig6-walker2d"
else
    skip "the Walker2d curves and Figure 6" "${walkers[*]}"
fi
# P1 on Walker2d: curriculum C against A for SAC and SAC-MoE, and Figure 6 of SAC-MoE (C).
p1=(sac-A sac-C sac-moe-A sac-moe-C)
if finished "$OUT_T3" "${p1[@]}"; then
    "$SACMOE" plot "${p1[@]/#/$OUT_T3/runs/}" --out "$DEST/curves-walker2d-p1.png"
    analyze_seeds "$OUT_T3" sac-moe-C walker-eval:0.1,1.0 10 "$DEST/fig6-walker2d-C"
else
    skip "the Walker2d P1 curves and Figure 6 of SAC-MoE (C)" "${p1[*]}"
fi
if finished "$OUT_T3" sac-uptrue-A sac-moe-A sac-dry; then
    for set in 1.0 0.1 0.1,1.0; do
        "$SACMOE" render --env walker2d --contexts "walker-eval:$set" --policy "$OUT_T3/runs/sac-uptrue-A/seed_0" \
            --policy "$OUT_T3/runs/sac-moe-A/seed_0" --policy "$OUT_T3/runs/sac-dry/seed_0" \
            --out "$DEST/fig5-walker2d-${set/,/-}.png"
    done
else
    skip "Figure 5" "sac-uptrue-A sac-moe-A sac-dry"
fi
