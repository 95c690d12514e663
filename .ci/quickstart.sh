#!/usr/bin/env bash
# Runs the README's quick-start commands exactly as written there (between the
# `<!-- quickstart:NAME -->` markers), so that CI tests what users copy.
set -euo pipefail
name="$1"
cmd=$(awk -v n="<!-- quickstart:$name -->" '
  $0 == n {grab=1; next}
  grab && /^```/ {if (inblock) exit; inblock=1; next}
  grab && inblock {print}
' README.md)
if [[ -z "$cmd" ]]; then echo "no quickstart:$name block in README.md" >&2; exit 2; fi
echo "+ $cmd"
bash -euo pipefail -c "$cmd"
