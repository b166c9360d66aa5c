"""Exception tree of the `edge_server` package."""


class EdgeError(Exception):
    """Base of every error raised by `edge_server`."""


class ConfigError(EdgeError):
    """The edge server's configuration is invalid; the message names the field."""


class RecognitionError(EdgeError):
    """A recogniser could not process its input (e.g. a degenerate cloud)."""


class DescriptorError(RecognitionError):
    """A shape descriptor cannot be computed for this cloud (too few points, collinear, ...)."""


class ModelError(EdgeError):
    """A model file is missing, malformed or does not match its model card."""


class CloudServiceError(EdgeError):
    """A public cloud service failed: HTTP error, malformed reply, timeout."""


class StorageError(EdgeError):
    """The map / knowledge store could not be read or written."""


class CloudHTTPError(CloudServiceError):
    """The public cloud answered with an HTTP error status (4xx/5xx); carries status and reason."""

    def __init__(self, message: str, *, http_status: int, service_status: str = "") -> None:
        super().__init__(message)
        self.http_status = http_status
        self.service_status = service_status


class CloudRateLimited(CloudHTTPError):
    """HTTP 429: the service asks us to wait `retry_after_s` seconds (None if not given)."""

    def __init__(self, message: str, *, retry_after_s: float | None) -> None:
        super().__init__(message, http_status=429, service_status="RESOURCE_EXHAUSTED")
        self.retry_after_s = retry_after_s


class CloudMalformedReply(CloudServiceError):
    """The public cloud's reply is not the documented JSON (bad JSON, missing fields, too big)."""


class CloudSkipped(CloudServiceError):
    """The service declined the image (CloudSight `skipped`/`timeout`, or no annotation at all)."""

    def __init__(self, message: str, *, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class CloudQuotaRefused(CloudServiceError):
    """The quota refused a public-cloud call (cloud/quota.py); `reason` says which limit."""

    def __init__(self, message: str, *, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


class CloudPrivacyError(CloudServiceError):
    """A crop could not be made fit to leave (face blur on, but the crop does not decode)."""


class CloudConfigError(ConfigError):
    """The cloud configuration (service, key, synonyms, simulator) is invalid."""


class MapError(EdgeError):
    """The semantic map or occupancy grid rejected an input (bad pose, scan, frame, ...)."""


class LocalisationError(MapError):
    """An object position cannot be computed (no valid depth, degenerate cloud, bad camera)."""


class ScanError(MapError):
    """A depth-derived scan is malformed (bad angles, ranges or sizes)."""


class TrainingError(EdgeError):
    """Bad input to `robocloud train --meshes` / `robocloud label` (one line per problem)."""


class KnowledgeError(EdgeError):
    """The learned-knowledge store rejected an operation (bad label, unknown label, bad views)."""


class WorkerPoolError(EdgeError):
    """The recognition worker pool lost a worker and could not run the task (it is rebuilt with
    bounded retries; past them it stays down and the daemon reports itself failed)."""


class VizError(EdgeError):
    """A visual-debugging recording cannot be made (the optional extra is missing, a bad path)."""
