"""`python -m envserver bench ...` and `echo`: what serving an env costs, measured.

- `step` (`bench step`): a served step beside the bare transports it rides on;
- `batch` (`bench batch`, `bench fleet`): a step in a batch of N; transitions/s from many servers;
- `env` (`bench ENV`, `bench all`): an env's own steps and renders, in-process;
- `peers` (`bench peers`): our step beside dm_env_rpc over gRPC and `AsyncVectorEnv`;
- `echo` (`python -m envserver echo`): the Zenoh and Unix-socket echo servers they compare with.
"""
