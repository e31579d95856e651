"""Serving an env over Zenoh: `python -m envserver serve` (PROTOCOL.md §1, §6 to §9, §11).

- `serve`: the process (session, keys, `alive` tokens, shutdown); `envload`: the env named on the
  command line, and its spec.
- `instance`: one served env and the thread it runs on; `service`: what each key does;
  `state`: the lease, the episode and the exactly-once caches; `watchdog`: the server-side bound
  on a call; `batch`: `step_batch` of a vectorised server.
- `recorder`: `serve --record DIR`, every episode as an `.npz` file.
- `router`: `python -m envserver router`, Zenoh's router for many hosts (no protocol state).

Messages are encoded and decoded by `envserver.wire`.
"""
