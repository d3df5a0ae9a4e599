"""Box conversions, IoU and GIoU against values worked out by hand."""

from __future__ import annotations

import torch

from slotvla.train.box_ops import (
    box_iou,
    cxcywh_to_xyxy,
    generalized_box_iou,
    paired_box_iou,
    paired_generalized_box_iou,
    xyxy_to_cxcywh,
)


def test_conversion_round_trip_and_known_values():
    b = torch.tensor([[0.5, 0.5, 0.2, 0.4]])
    xyxy = cxcywh_to_xyxy(b)
    assert torch.allclose(xyxy, torch.tensor([[0.4, 0.3, 0.6, 0.7]]))
    g = torch.rand(10, 4)
    assert torch.allclose(xyxy_to_cxcywh(cxcywh_to_xyxy(g)), g, atol=1e-6)


def test_iou_and_giou_by_hand():
    a = torch.tensor([[0.0, 0.0, 0.2, 0.2]])
    same = a.clone()
    half = torch.tensor([[0.1, 0.0, 0.3, 0.2]])  # overlap 0.1 x 0.2 = 0.02; union 0.06
    apart = torch.tensor([[0.4, 0.0, 0.6, 0.2]])  # no overlap; enclosing 0.6 x 0.2 = 0.12; union 0.08
    others = torch.cat([same, half, apart])
    iou = box_iou(a, others)[0]
    assert torch.allclose(iou, torch.tensor([1.0, 1 / 3, 0.0]), atol=1e-5)
    giou = generalized_box_iou(a, others)[0]
    # half: enclosing 0.3 x 0.2 = 0.06 = union, so GIoU = IoU; apart: 0 - (0.12 - 0.08) / 0.12
    assert torch.allclose(giou, torch.tensor([1.0, 1 / 3, -1 / 3]), atol=1e-5)
    assert torch.allclose(paired_generalized_box_iou(a.expand(3, 4), others), giou, atol=1e-6)
    assert torch.allclose(paired_box_iou(a.expand(3, 4), others), iou, atol=1e-6)


def test_giou_has_a_gradient_where_iou_has_none():
    a = torch.tensor([[0.0, 0.0, 0.2, 0.2]])
    b = torch.tensor([[0.5, 0.0, 0.7, 0.2]], requires_grad=True)
    generalized_box_iou(a, b).sum().backward()
    # moving b left (towards a) raises GIoU: d GIoU / d x0 < 0
    assert b.grad[0, 0] < 0
