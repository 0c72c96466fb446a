"""Mission execution onboard: the executor (missions → reference windows, size targets and the
controller's payload), its planning pieces, and the online payload estimator."""
from onboard.missions.config import ExecutorConfig
from onboard.missions.executor import MissionExecutor, Segment, builtin_sequence
from onboard.missions.payload_estimator import EstimatorConfig, PayloadEstimate, PayloadEstimator
from onboard.service.ports import VehicleSnapshot

__all__ = ["ExecutorConfig", "MissionExecutor", "Segment", "VehicleSnapshot", "builtin_sequence",
           "EstimatorConfig", "PayloadEstimate", "PayloadEstimator"]
