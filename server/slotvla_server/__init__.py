"""SlotVLA policy server: a stateful gRPC service with cross-episode dynamic batching.

`app.PolicyServer` assembles it; `service` holds the rpc handlers, `sessions` the live episodes,
`batcher` the cross-episode batching, `observations` the request checks, `errors` the status codes,
`metrics` the Prometheus metrics, `settings` the configuration. `slotvla serve` and `slotvla bench`
are in `commands/`.
"""
