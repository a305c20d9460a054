"""``labflow serve``: the store's HTTP server, its browser view and the remotes that push and pull through it.

Modules: :mod:`app` (the Starlette application: routes, tokens on every request, size limits),
:mod:`tokens` (access tokens, kept hashed in the store folder), :mod:`listing` (the records table,
from the catalog alone), :mod:`views` and :mod:`images` (record pages; arrays drawn from the
samples shown), :mod:`lineage` (the ancestry graph), :mod:`transfer` (what push and pull carry) and
:mod:`remotes` (the client's side: named remotes, push, pull).
"""
