"""SlotVLA policy server: a stateful gRPC service with cross-episode dynamic batching.

`app.PolicyServer` assembles it; `service` holds the rpc handlers, `sessions` the live episodes,
`batcher` the cross-episode batching, `observations` the request checks, `errors` the status codes,
`metrics` the Prometheus metrics, `settings` the configuration. `slotvla serve` is in `commands/`;
`spawn` starts it in a child process and waits until it is SERVING. Benchmarks are in `slotvla_bench`.
"""
