"""A Hydra launcher that runs each job of a multirun as a Ray task (``hydra/launcher=ray``).

hydra-ray-launcher pins a Ray release that does not install on current Pythons; this
plugin needs only Ray itself. ``address`` picks the cluster (None: ``ray.init()`` starts
or joins a local one; ``"auto"``: the cluster this machine belongs to).
"""
