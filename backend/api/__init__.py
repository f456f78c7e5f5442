"""HTTP and WebSocket routers, one module per resource (telemetry, links), their dependencies
(``deps.py``) and the JSON problem bodies every error answers with (``problems.py``)."""
