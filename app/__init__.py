"""liaison service: REST API, durable SQLite job queue, workers and the dashboard host.

The engine (``liaison/``) stays pure; this package adapts values in and out of it.
"""
