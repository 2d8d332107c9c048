"""Errors raised by the bundled renderer."""


class SceneError(ValueError):
    """A problem in a scene description, located by its JSON path (``objects[2].radii``)."""

    def __init__(self, path, message, problems=None):
        self.path = path
        self.message = message
        # every problem found, as (path, message) pairs; the first is (path, message)
        self.problems = list(problems) if problems else [(path, message)]
        super().__init__(f"{path}: {message}" if path else message)


class RenderCancelled(Exception):
    """Raised by render_scene when its cancel callback asked it to stop."""
