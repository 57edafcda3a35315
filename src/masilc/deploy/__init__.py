"""A distributed runtime: each agent as its own process, talking to its neighbours over Eclipse Zenoh.

``masilc agent`` runs one agent (:mod:`masilc.deploy.agent`) with only
its own plant, identification, law state and checkpoint; ``masilc
deploy`` starts all of them on this machine and merges their results
(:mod:`masilc.deploy.launch`, :mod:`masilc.deploy.merge`).  Messages and
keys: :mod:`masilc.deploy.wire`; the Zenoh session:
:mod:`masilc.deploy.transport` and :mod:`masilc.deploy.endpoints`; what
one agent holds and which laws can run distributed:
:mod:`masilc.deploy.local`.  Needs the ``deploy`` extra (``eclipse-zenoh``).
"""
