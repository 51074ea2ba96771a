"""Cross-entropy gradient of a :class:`~.nets.PolicyNet` by hand-written backpropagation in NumPy.

Why. One CLEAR step (batch 32, seed paper §Methods) through torch autograd cost about 600 µs here, almost
all of it per-op dispatch and graph bookkeeping for tensors of a few thousand numbers; the same
arithmetic as ~40 NumPy calls on preallocated float32 buffers costs a fraction of that. The net stays a
torch module: its parameters and gradients are views into flat tensors (:func:`.learner.flatten_parameters`)
whose memory NumPy shares, so the gradient written here is ``param.grad`` and a test checks it
against autograd for all three net kinds.

The nets are MLPs with ReLU after every layer but the last, where the predictions join as extra input
columns of one layer (``input_gvf``: layer 0; ``latent_gvf``: the first head layer; ``control``: none).
Those columns live in that layer's input buffer, so no concatenation is computed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .nets import PolicyNet, prediction_layer

F32 = NDArray[np.float32]


class BatchGradient:
    """Mean cross-entropy and its gradient for batches of a fixed size ``batch``."""

    def __init__(self, net: PolicyNet, batch: int) -> None:
        layers = net.linear_layers()
        if any(m.weight.grad is None or m.bias.grad is None for m in layers):
            raise ValueError("the net's parameters need preallocated gradients (flatten_parameters)")
        self.batch = batch
        self.n_signals, self.n_predictions = net.n_signals, net.n_predictions
        self.pred_layer = prediction_layer(net)
        self._w = [m.weight.detach().numpy() for m in layers]  # shares memory with the torch parameters
        self._b = [m.bias.detach().numpy() for m in layers]
        self._gw = [m.weight.grad.numpy() for m in layers]  # type: ignore[union-attr]
        self._gb = [m.bias.grad.numpy() for m in layers]  # type: ignore[union-attr]
        f32 = np.float32
        self._x = [np.zeros((batch, w.shape[1]), f32) for w in self._w]  # each layer's input
        # each layer's output (post-ReLU); it is the next layer's input buffer unless predictions join there
        self._z = [
            self._x[i + 1]
            if i + 1 < len(self._w) and i + 1 != self.pred_layer
            else np.zeros((batch, w.shape[0]), f32)
            for i, w in enumerate(self._w)
        ]
        self._dx = [np.zeros((batch, w.shape[1]), f32) for w in self._w]  # gradient w.r.t. each input
        self._mask = [np.zeros((batch, w.shape[0]), bool) for w in self._w]
        self._rows = np.arange(batch)
        self.first = 0  # the first layer that learns: backpropagation stops at its weights
        self._row_max = np.zeros((batch, 1), f32)
        self._row_sum = np.zeros((batch, 1), f32)

    def loss_and_grad(self, signals: F32, predictions: F32, labels: NDArray[np.int64]) -> float:
        """Forward + backward on one batch; writes the gradient into the net's ``.grad`` (of the layers
        from :attr:`first` on) and returns the loss."""
        x, z, n_s, n_p = self._x, self._z, self.n_signals, self.n_predictions
        x[0][:, :n_s] = signals
        if self.pred_layer >= 0:
            x[self.pred_layer][:, x[self.pred_layer].shape[1] - n_p :] = predictions
        last = len(self._w) - 1
        for i, (w, b) in enumerate(zip(self._w, self._b, strict=True)):
            np.matmul(x[i], w.T, out=z[i])
            z[i] += b
            if i < last:
                np.maximum(z[i], 0.0, out=z[i])
                if z[i] is not x[i + 1]:
                    x[i + 1][:, : z[i].shape[1]] = z[i]
        # softmax cross-entropy; its gradient w.r.t. the logits is (softmax - onehot) / batch
        g = z[last]
        # ufunc reduce methods: np.max / np.sum wrappers cost more than the arithmetic at these sizes
        np.maximum.reduce(g, axis=1, keepdims=True, out=self._row_max)
        g -= self._row_max
        z_true = g[self._rows, labels]
        np.exp(g, out=g)
        np.add.reduce(g, axis=1, keepdims=True, out=self._row_sum)
        g /= self._row_sum
        loss = float(np.add.reduce(np.log(self._row_sum[:, 0]) - z_true)) / self.batch
        g[self._rows, labels] -= 1.0
        g *= np.float32(1.0 / self.batch)
        for i in range(last, -1, -1):
            np.matmul(g.T, x[i], out=self._gw[i])
            np.add.reduce(g, axis=0, out=self._gb[i])
            if i == self.first:  # layers before it keep their weights (ContinualLearner.fix_layers)
                break
            np.matmul(g, self._w[i], out=self._dx[i])
            prev = z[i - 1]
            np.greater(prev, 0.0, out=self._mask[i - 1])
            np.multiply(self._dx[i][:, : prev.shape[1]], self._mask[i - 1], out=prev)  # prev becomes dL/dz
            g = prev
        return loss
