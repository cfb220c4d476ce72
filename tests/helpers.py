"""Pieces shared by the objective tests: the tiny square datasets and a stand-in store run."""

from test_offline_data import square_episode, write_squares

__all__ = ["SMALL", "Recorder", "square_episode", "write_squares"]

SMALL = 32  # 32x32 square frames keep the learning tests fast


class Recorder:
    """A stand-in for a store run that keeps what the trainer logs.

    `id` ends up as the encoder checkpoint's run_id (test_objectives checks it is 1).
    """

    id = 1

    def __init__(self):
        self.logs, self.checkpoint = [], None

    def log(self, step, metrics):
        self.logs.append((step, dict(metrics)))

    def set_checkpoint(self, path):
        self.checkpoint = path

    def add_artifact(self, kind, path):
        pass

    def first(self, key):
        """The value of `key` at the first logged step."""
        return self.logs[0][1][key]
