"""Lightning callbacks (lambda schedule, test report) and the Hydra sweep-summary callback."""

from cariface.callbacks.lambda_schedule import LambdaSchedule
from cariface.callbacks.test_report import TestReport

__all__ = ["LambdaSchedule", "TestReport"]
