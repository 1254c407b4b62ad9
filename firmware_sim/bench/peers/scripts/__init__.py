"""What runs inside a peer's own venv: the `*_peer.py` scripts and peer_io, the exchange format.

A script's own folder is the first entry of its sys.path, so this folder holds nothing else: a
module here named like a package a script imports would be imported instead of it (the bench's
tinympc.py, once beside tinympc_peer.py, hid the TinyMPC package).
"""
