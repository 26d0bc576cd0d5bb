"""The BEVPlace inference network in PyTorch, with the parameter names of the authors' checkpoints.

Layers only; the image pipeline around them lives in reference.py (step by step) and graph.py (ONNX).
"""

import torch
import torch.nn as nn
import torch.nn.functional as F

LOCAL_DIM = 128
CLUSTERS = 64


def l2_normalize(x, dim, eps=1e-6):
    """x / max(||x||, eps) along dim (the authors' clamp-based normalisation)."""
    return x / torch.clamp(torch.norm(x, 2, dim, keepdim=True), min=eps)


class LightCNN(nn.Module):
    """Feature extractor: two stages of 5x5 convs with instance norm, one 2x2 average pool."""

    def __init__(self):
        super().__init__()
        self.conv0 = nn.Sequential(
            nn.Conv2d(3, 16, 5, 1, 2, bias=False),
            nn.InstanceNorm2d(16),
            nn.ReLU(),
            nn.Conv2d(16, 32, 5, 1, 2, bias=False),
            nn.InstanceNorm2d(32),
            nn.ReLU(),
            nn.AvgPool2d(2, 2),
        )
        self.conv1 = nn.Sequential(
            nn.Conv2d(32, 32, 5, 1, 2, bias=False),
            nn.InstanceNorm2d(32),
            nn.ReLU(),
            nn.Conv2d(32, 32, 5, 1, 2, bias=False),
            nn.InstanceNorm2d(32),
        )

    def forward(self, x):
        return l2_normalize(self.conv1(self.conv0(x)), dim=1)


def _block(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, 64, 3, 1, 1), nn.ReLU(), nn.Conv2d(64, cout, 3, 1, 1))


class BilinearGroupCNN(nn.Module):
    """Two residual conv branches over the 5x5 scale-rotation group, combined by a bilinear product."""

    def __init__(self):
        super().__init__()
        for net, out in (("network1", 8), ("network2", 16)):
            setattr(self, f"{net}_embed1", _block(32, 64))
            setattr(self, f"{net}_embed1_short", nn.Conv2d(32, 64, 1, 1))
            setattr(self, f"{net}_embed2", _block(64, 64))
            setattr(self, f"{net}_embed2_short", nn.Conv2d(64, 64, 1, 1))
            setattr(self, f"{net}_embed3", _block(64, out))

    def branch(self, net, x):
        """One branch: two residual blocks, then the projection to 8 or 16 channels."""
        x = F.relu(getattr(self, f"{net}_embed1")(x) + getattr(self, f"{net}_embed1_short")(x))
        x = F.relu(getattr(self, f"{net}_embed2")(x) + getattr(self, f"{net}_embed2_short")(x))
        return getattr(self, f"{net}_embed3")(x)

    def forward(self, g):
        """g: [n, 32, S, 5] group features (S = 5 scales, fewer in a variant) -> [n, 128] local features."""
        n = g.shape[0]
        x1 = self.branch("network1", g).reshape(n, 8, -1)
        x2 = self.branch("network2", g).reshape(n, 16, -1).permute(0, 2, 1)
        return l2_normalize(torch.bmm(x1, x2).reshape(n, LOCAL_DIM), dim=1)


class NetVLAD(nn.Module):
    """NetVLAD (v1: 1x1 conv without bias gives the soft assignment) with intra- and L2-normalisation."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(LOCAL_DIM, CLUSTERS, kernel_size=1, bias=False)
        self.centroids = nn.Parameter(torch.rand(CLUSTERS, LOCAL_DIM))
        # Present in the authors' checkpoints, unused by the forward pass.
        self.wq = nn.Linear(LOCAL_DIM, 64)
        self.wk = nn.Linear(LOCAL_DIM, 64)

    def forward(self, x):
        """x: [n, 128] local features -> [8192] descriptor."""
        logits = x @ self.conv.weight[:, :, 0, 0].t()
        assign = F.softmax(logits, dim=1)
        vlad = assign.t() @ x - assign.sum(0)[:, None] * self.centroids
        vlad = F.normalize(vlad, p=2, dim=1)
        return F.normalize(vlad.reshape(-1), p=2, dim=0)


class Extractor(nn.Module):
    """Holds the CNN under the checkpoint's `encoder.extractor.extractor` prefix."""

    def __init__(self):
        super().__init__()
        self.extractor = LightCNN()


class Embedder(nn.Module):
    """Holds the group CNN under the checkpoint's `encoder.embedder.embedder` prefix."""

    def __init__(self):
        super().__init__()
        self.embedder = BilinearGroupCNN()


class Encoder(nn.Module):
    """The checkpoint's `encoder` prefix."""

    def __init__(self):
        super().__init__()
        self.extractor = Extractor()
        self.embedder = Embedder()


class BEVPlaceNet(nn.Module):
    """All parameters of BEVPlace, named as in the authors' `state_dict`."""

    def __init__(self):
        super().__init__()
        self.encoder = Encoder()
        self.netvlad = NetVLAD()

    @property
    def cnn(self):
        return self.encoder.extractor.extractor

    @property
    def group_cnn(self):
        return self.encoder.embedder.embedder


def load_checkpoint(path):
    """Load a `torch.save` checkpoint ({'state_dict': ...} or a bare state dict) with the authors' keys."""
    blob = torch.load(path, map_location="cpu", weights_only=False)
    state = blob["state_dict"] if isinstance(blob, dict) and "state_dict" in blob else blob
    state = {k.removeprefix("module."): v for k, v in state.items()}
    net = BEVPlaceNet()
    missing, unexpected = net.load_state_dict(state, strict=False)
    needed = [k for k in missing if not k.startswith(("netvlad.wq", "netvlad.wk"))]
    if needed or unexpected:
        raise ValueError(f"checkpoint {path} does not fit BEVPlace: missing {needed}, unexpected {unexpected}")
    return net.eval()
