"""The paper's four predictor networks (paper section 3.3) and a streaming CNN-LSTM.

All work on normalised features (:mod:`gcs.prediction.features`): a window of W samples
(B, W, 12) and the throttle at the newest sample (B, 4) -> the change to the next sample
(B, 12). Those are the defaults of ``features``, ``controls`` and ``outputs``: on top of a
learned response (:mod:`gcs.prediction.response_network`) the same architectures see other
quantities. Convolutions are 'valid' (no padding), so the CNN-LSTM's LSTMs run over W - 4
samples.

``cnn_lstm_stream`` is the CNN-LSTM made causal for multi-step rollout: its convolutions
look back over the last 3 inputs of their layer and its LSTM state carries from one step to
the next, so each prediction costs one convolution column and one LSTM step instead of a
re-run over the whole window (about 10x fewer operations). It is trained on sequences.

Every model offers the same stepping interface for rollout: ``start`` digests the W - 1
oldest history samples into a memory, ``step`` takes the newest sample and the throttle,
returns the change and the updated memory, ``select`` picks batch rows of a memory.
"""

from __future__ import annotations

import torch
from torch import nn

from gcs.prediction.features import FEATURES

THROTTLES = 4
HIDDEN = 50
KERNEL = 3
DROPOUT = 0.2


def _mlp(inputs: int, layers: int, outputs: int = FEATURES) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += [nn.Linear(inputs, HIDDEN), nn.ReLU()]
        inputs = HIDDEN
    return nn.Sequential(*mods, nn.Linear(inputs, outputs))


def _convs(inputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(inputs, HIDDEN, KERNEL), nn.ReLU(), nn.Conv1d(HIDDEN, HIDDEN, KERNEL), nn.ReLU())


class WindowModel(nn.Module):
    """Base of the paper's window models: the memory is the W - 1 previous samples."""

    def start(self, history: torch.Tensor) -> torch.Tensor:
        return history

    @staticmethod
    def select(memory: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """The memories of batch rows ``index``."""
        return memory[index]

    def step(self, memory: torch.Tensor, x: torch.Tensor, sigma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        window = torch.cat([memory, x[:, None]], dim=1)
        return self(window, sigma), window[:, 1:]


class CnnLstm(WindowModel):
    """Conv1d 50 k3, Conv1d 50 k3, LSTM 50, LSTM 50, dropout, concat throttle, FC 50, FC 50, out."""

    def __init__(self, window: int, features: int = FEATURES, controls: int = THROTTLES, outputs: int = FEATURES):
        super().__init__()
        self.convs = _convs(features)
        self.lstm = nn.LSTM(HIDDEN, HIDDEN, num_layers=2, batch_first=True)
        self.dropout = nn.Dropout(DROPOUT)
        self.head = _mlp(HIDDEN + controls, 2, outputs)

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        z = self.convs(x.transpose(1, 2)).transpose(1, 2)
        out, _ = self.lstm(z)
        return self.head(torch.cat([self.dropout(out[:, -1]), sigma], dim=1))


class Lstm(WindowModel):
    """LSTM 50, LSTM 50, concat throttle, FC 50 x 3, out."""

    def __init__(self, window: int, features: int = FEATURES, controls: int = THROTTLES, outputs: int = FEATURES):
        super().__init__()
        self.lstm = nn.LSTM(features, HIDDEN, num_layers=2, batch_first=True)
        self.head = _mlp(HIDDEN + controls, 3, outputs)

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(x)
        return self.head(torch.cat([out[:, -1], sigma], dim=1))


class Cnn(WindowModel):
    """Conv1d 50 k3, Conv1d 50 k3, flatten, concat throttle, FC 50 x 3, out."""

    def __init__(self, window: int, features: int = FEATURES, controls: int = THROTTLES, outputs: int = FEATURES):
        super().__init__()
        self.convs = _convs(features)
        self.head = _mlp(HIDDEN * (window - 2 * (KERNEL - 1)) + controls, 3, outputs)

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        z = self.convs(x.transpose(1, 2)).flatten(1)
        return self.head(torch.cat([z, sigma], dim=1))


class Fc(WindowModel):
    """Flattened window and throttle, FC 50 x 5, out."""

    def __init__(self, window: int, features: int = FEATURES, controls: int = THROTTLES, outputs: int = FEATURES):
        super().__init__()
        self.head = _mlp(window * features + controls, 5, outputs)

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([x.flatten(1), sigma], dim=1))


class StreamingCnnLstm(nn.Module):
    """Causal Conv1d 50 k3 x 2, LSTM 50 x 2 with carried state, dropout, concat throttle, FC 50 x 2, out.

    ``forward`` maps a sequence (B, L, 12) with its throttles (B, L, 4) to the change after
    every sample (B, L, 12), starting from zero memory (the same zeros ``start`` begins from).
    """

    def __init__(self, window: int, features: int = FEATURES, controls: int = THROTTLES, outputs: int = FEATURES):
        super().__init__()
        self.conv1 = nn.Conv1d(features, HIDDEN, KERNEL)
        self.conv2 = nn.Conv1d(HIDDEN, HIDDEN, KERNEL)
        self.lstm = nn.LSTM(HIDDEN, HIDDEN, num_layers=2, batch_first=True)
        self.dropout = nn.Dropout(DROPOUT)
        self.head = _mlp(HIDDEN + controls, 2, outputs)

    def forward(self, x: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        pad = KERNEL - 1
        z = torch.relu(self.conv1(nn.functional.pad(x.transpose(1, 2), (pad, 0))))
        z = torch.relu(self.conv2(nn.functional.pad(z, (pad, 0)))).transpose(1, 2)
        out, _ = self.lstm(z)
        return self.head(torch.cat([self.dropout(out), sigma], dim=2))

    def start(self, history: torch.Tensor):
        """Memory after the history (B, W - 1, 12): one sequence pass, the same as stepping through it."""
        pad = KERNEL - 1
        x = nn.functional.pad(history.transpose(1, 2), (pad, 0))
        z1 = nn.functional.pad(torch.relu(self.conv1(x)), (pad, 0))
        z2 = torch.relu(self.conv2(z1)).transpose(1, 2)
        _, (h, c) = self.lstm(z2)
        return x[:, :, -pad:], z1[:, :, -pad:], h, c

    @staticmethod
    def select(memory, index: torch.Tensor):
        """The memories of batch rows ``index`` (the LSTM state has the layer axis first)."""
        buf1, buf2, h, c = memory
        return buf1[index], buf2[index], h[:, index], c[:, index]

    def step(self, memory: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], x: torch.Tensor,
             sigma: torch.Tensor):
        """One sample in, one change out, in few operators (eager overhead is per operator, and at
        planner batch sizes it is most of the cost): each convolution's new column is one matrix
        product on its buffered inputs, each LSTM cell one product on [input, h] for all gates."""
        buf1, buf2, h, c = memory
        w = self._step_weights()
        col1 = torch.cat([buf1, x[:, :, None]], dim=2)
        z1 = torch.relu(torch.addmm(w[0], col1.flatten(1), w[1]))
        col2 = torch.cat([buf2, z1[:, :, None]], dim=2)
        z = torch.relu(torch.addmm(w[2], col2.flatten(1), w[3]))
        hs, cs = [], []
        for layer in range(2):
            gates = torch.addmm(w[4 + 2 * layer], torch.cat([z, h[layer]], dim=1), w[5 + 2 * layer])
            act = torch.sigmoid(gates)
            i, f, o = act[:, :HIDDEN], act[:, HIDDEN:2 * HIDDEN], act[:, 3 * HIDDEN:]
            c_new = torch.addcmul(f * c[layer], i, torch.tanh(gates[:, 2 * HIDDEN:3 * HIDDEN]))
            z = o * torch.tanh(c_new)
            hs.append(z)
            cs.append(c_new)
        change = self.head(torch.cat([z, sigma], dim=1))
        return change, (col1[:, :, 1:], col2[:, :, 1:], torch.stack(hs), torch.stack(cs))

    def _step_weights(self) -> list[torch.Tensor]:
        """Biases and transposed weights in the shapes ``step`` multiplies by, made once per parameter version (with
        gradients on, every time: a network trained through its own rollouts needs them differentiable)."""
        if torch.is_grad_enabled():
            return self._arranged_weights()
        version = tuple(p._version for p in self.parameters())
        if getattr(self, "_weights_version", None) != version:
            self._weights = [t.detach().contiguous() for t in self._arranged_weights()]
            self._weights_version = version
        return self._weights

    def _arranged_weights(self) -> list[torch.Tensor]:
        weights = [self.conv1.bias, self.conv1.weight.flatten(1).t(), self.conv2.bias, self.conv2.weight.flatten(1).t()]
        for layer in range(2):
            lstm = [getattr(self.lstm, f"{k}_l{layer}") for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
            weights += [lstm[2] + lstm[3], torch.cat([lstm[0], lstm[1]], dim=1).t()]
        return weights


ARCHITECTURES: dict[str, type[nn.Module]] = {
    "cnn_lstm": CnnLstm,
    "cnn_lstm_stream": StreamingCnnLstm,
    "lstm": Lstm,
    "cnn": Cnn,
    "fc": Fc,
}
SEQUENCE_MODELS = {"cnn_lstm_stream"}


def build(architecture: str, window: int, features: int = FEATURES, controls: int = THROTTLES,
          outputs: int = FEATURES, zero_start: bool = False) -> nn.Module:
    """An architecture by name; ``zero_start``: its output layer zero, so that it starts predicting nothing (a
    residual network then begins exactly where its nominal model is)."""
    try:
        cls = ARCHITECTURES[architecture]
    except KeyError:
        raise ValueError(f"unknown model {architecture!r}; choose one of {', '.join(ARCHITECTURES)}") from None
    network = cls(window, features, controls, outputs)
    if zero_start:
        nn.init.zeros_(network.head[-1].weight)
        nn.init.zeros_(network.head[-1].bias)
    return network
