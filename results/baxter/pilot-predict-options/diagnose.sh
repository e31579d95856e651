#!/usr/bin/env bash
# `agent diagnose` on every run of one seed of this experiment: results/baxter/pilot-predict-options/diagnose.sh SEED
# -> results/baxter/pilot-predict-options/diagnose-seedSEED.txt (scripts/diagnose_twin.sh does the work).
exec scripts/diagnose_twin.sh results/baxter/pilot-predict-options "${1:-0}"
