"""``labflow serve``: the store's HTTP server, its browser view and the remotes that push and pull through it.

Modules: :mod:`tokens` (access tokens, stored hashed in the store), :mod:`app` (the Starlette
application: routes, authentication, size limits), :mod:`listing` (the records table from the
catalog), :mod:`images` (arrays as PNG images, read only where shown), :mod:`remotes` (the client's
side: named remotes, push and pull).
"""
