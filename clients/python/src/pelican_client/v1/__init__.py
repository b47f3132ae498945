"""grpcio stubs of ``proto/pelican/v1/*.proto``, written by ``clients/python/generate.py``.

Do not edit the ``*_pb2*`` files by hand: regenerate them, and ``generate.py --check`` (run by
``run_tests.sh``) fails when they differ from what the pinned grpcio-tools produces.
"""
