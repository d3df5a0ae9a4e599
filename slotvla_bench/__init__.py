"""Benchmarks of SlotVLA Serve, kept out of the server and its image: `python -m slotvla_bench.NAME`.

`serving` (with `pairwise`, `grpc_floor` and `cpu_affinity`) is `slotvla bench`; `eval_throughput` is
`slotvla eval-bench` (their flags are in `commands/`). The rest are scripts: `policy_step`, `render_cost`,
`fuzz`, `websocket_compare` (against `websocket_server`), `action_agreement`, `paper_scale`.
Nothing in the product imports this package.
"""
