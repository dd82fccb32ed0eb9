import pytest
import torch
from toys import RecordingModel


@pytest.fixture
def model() -> RecordingModel:
    torch.manual_seed(0)
    return RecordingModel()
