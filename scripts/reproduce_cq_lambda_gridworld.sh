#!/usr/bin/env bash
# Paper 002 (Kartoun et al., RA 2005): Tables 1-2 and the convergence figure, then print the
# markdown table with the paper's numbers beside ours. Extra arguments go to the CLI,
# e.g. --runs 200 or --out /tmp/results.
set -euo pipefail
out=$(jaxmarl-lab reproduce cq-lambda-gridworld "$@" | sed -n 's/^outputs: //p')
cat "$out/tables/tables.md"
echo "figures: $out/figures"
