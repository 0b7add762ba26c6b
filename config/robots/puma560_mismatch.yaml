# The PUMA 560's mismatched plant for the benchmarks and the soak (benchmark_mismatch in
# cell_tables.resources): model parameters no controller models. A 2 kg payload at the
# wrist centre (the config's payload_link and payload_com_m) and the published friction.
description: 2 kg payload + published friction, unmodelled   # the benchmarks' label
payload_kg: 2.0
friction_file: puma560_published_friction.yaml   # beside this file
