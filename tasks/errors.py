"""The errors of extraction, in one place.

`ExtractionError` and its subclasses say why a clip (or every clip of a video) could not be extracted: the unit
records the exception's class name and message in a 'failed' trajectories row and moves on; none of these stops
a unit. `BackendError` is raised when the backends are built, before any clip: it fails the unit's attempt (a
recorded failure that `rerun-failed` retries). `EndpointError` (a VLM endpoint that cannot be reached) also fails
the unit rather than a clip.
"""
from egolake.errors import EgolakeError


class ExtractionError(EgolakeError):
    """Base class: the clip cannot be extracted; the message names the clip and the stage."""


class MissingInputError(ExtractionError):
    """A chosen backend needs an input the clip does not carry (e.g. `sensor` depth without a depth stream)."""


class BackendError(ExtractionError):
    """A backend name is unknown, or a learned backend cannot load its weights."""


class EmptyMaskError(ExtractionError):
    """Segmentation found no (or too small an) object region on the start frame."""


class TooFewTrackedPointsError(ExtractionError):
    """Too few object or background points survived tracking (or had valid depth) in some frame."""


class StartNotLinkedError(TooFewTrackedPointsError):
    """No frame after the start frame could be fitted to it for longer than the gap allowed: what the start frame
    shows of the object (a sliver coming into sight) is too little to follow."""


class RegistrationError(ExtractionError):
    """Camera-motion removal failed: too few background points, or a registration below the fitness floor."""


class RotationFitError(ExtractionError):
    """The rigid fit of the object points has too few inliers to be trusted in some frame."""


class NoInitialPairError(ExtractionError):
    """COLMAP could not initialize a reconstruction (a video without intrinsics): the paper drops such videos."""

    def __str__(self) -> str:
        return f"no_initial_pair: {super().__str__()}"


class InvalidActionError(ExtractionError):
    """Stage 1 judged the candidate not an object interaction (the original's `invalid` answer)."""


class VLMResponseError(ExtractionError):
    """The VLM answered neither `start frame: i, end frame: j` (with 0 <= i < j < frames) nor `invalid`."""


class EndpointError(EgolakeError):
    """The chat-completions endpoint cannot be reached or fails (HTTP error, timeout, malformed JSON). Not a
    per-clip failure: it stops the unit, so that `rerun-failed` retries it once the endpoint is back."""
