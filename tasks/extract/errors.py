"""Why a clip could not be extracted. The caller records the exception's class name and message in a 'failed'
trajectories row and moves on; none of these should stop a shard."""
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


class RegistrationError(ExtractionError):
    """Camera-motion removal failed: too few background points, or a registration below the fitness floor."""


class RotationFitError(ExtractionError):
    """The rigid fit of the object points has too few inliers to be trusted in some frame."""
