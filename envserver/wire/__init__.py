"""The wire format of protocol v1 (schemas/PROTOCOL.md): what travels, in canonical bytes.

- `protocol`: every message as a typed dataclass, with canonical encoding and checked decoding;
  `fields`: how one field of a message is checked and written.
- `ndarray`: the protocol's ndarray <-> numpy; `values`: free-form maps (`info`, `metadata`,
  `options`); `spaces`: Gymnasium spaces <-> space maps; `space_values`: a space's values
  (observations, actions) <-> wire values, checked in the protocol's order; `constraints`: the
  spec's constraints in canonical form.
- `replies`: the reset and step replies' bytes written directly, byte for byte `protocol.encode`'s.

Nothing here opens a Zenoh session: the server (`envserver.server`) and the client
(`envserver.client`) both build on it; the errors it raises are `envserver.errors`'.
"""
