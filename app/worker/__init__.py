"""The worker: claims tasks from SQLite with a lease and runs them through an executor."""

from app.worker.runner import Worker

__all__ = ["Worker"]
