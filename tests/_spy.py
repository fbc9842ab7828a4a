"""A controller that records what the simulator lets it know (shared by the simulator's tests)."""

from fieldctl.vehicle import velocity_vectors


class Spy:
    """Records every view the simulator hands it, and flies straight ahead."""

    name = "spy"

    def __init__(self):
        self.views = []

    def reset(self, scenario, rng):
        pass

    def command(self, view):
        self.views.append(view)
        return velocity_vectors(view.state)
