"""Losses against values computed by hand (reference §5, paper Eqs. 5-11).

Two tuples in 2-D (descriptors need not be unit vectors for the arithmetic), P = 2, N = 3.
Squared distances, worked out once here and used by every test below:

tuple A: q = (0, 0)
    positives (1, 0), (0, 1/2)       d(q, p) = 1, 1/4        hardest 1, closest 1/4
    negatives (1, 1), (0, 1), (2, 0) d(q, n) = 2, 1, 4
    other n* = (0, 2)                d(n*, n) = 1+1=2, 0+1=1, 4+4=8
tuple B: q = (1, 1)
    positives (1, 3/2), (3, 1)       d(q, p) = 1/4, 4        hardest 4, closest 1/4
    negatives (1, 3), (3, 3), (0, 1) d(q, n) = 4, 8, 1
    other n* = (2, 2)                d(n*, n) = 1+1=2, 1+1=2, 4+1=5
"""

from fractions import Fraction as F

import pytest
import torch

from prbench.errors import PrbenchError, UnknownNameError
from prbench.losses import build_loss
from prbench.catalog import LOSSES


def batch():
    q = torch.tensor([[0, 0], [1, 1]], dtype=torch.float64)
    pos = torch.tensor([[[1, 0], [0, 0.5]], [[1, 1.5], [3, 1]]], dtype=torch.float64)
    neg = torch.tensor([[[1, 1], [0, 1], [2, 0]], [[1, 3], [3, 3], [0, 1]]], dtype=torch.float64)
    other = torch.tensor([[0, 2], [2, 2]], dtype=torch.float64)
    return q, pos, neg, other


def value(name, **params):
    return float(build_loss(name, **params)(*batch()))


def test_the_five_losses_are_registered():
    from prbench import losses

    five = {"triplet": losses.TripletLoss, "lazy_triplet": losses.LazyTripletLoss,
            "quadruplet": losses.QuadrupletLoss, "lazy_quadruplet": losses.LazyQuadrupletLoss,
            "hphn_quadruplet": losses.HPHNQuadrupletLoss}
    assert set(five) <= set(LOSSES.names())  # plugins may add more
    assert all(LOSSES.get(name) is cls for name, cls in five.items())
    assert LOSSES.canonical("HPHN") == "hphn_quadruplet"
    assert LOSSES.canonical("lazy-quadruplet") == "lazy_quadruplet"


@pytest.mark.parametrize("name,params,expected", [
    # triplet, hardest, α = 1/2: A: [3/2-2]+ + [3/2-1]+ + [3/2-4]+ = 1/2;
    #                              B: [9/2-4]+ + [9/2-8]+ + [9/2-1]+ = 1/2 + 7/2 = 4;  mean 9/4
    ("triplet", {}, F(9, 4)),
    # triplet, closest, α = 1/2: A: [3/4-2, 3/4-1, 3/4-4]+ = 0; B: [3/4-4, 3/4-8, 3/4-1]+ = 0
    ("triplet", {"positive": "closest"}, F(0)),
    # triplet, closest, α = 1: A: [5/4-1]+ = 1/4; B: [5/4-1]+ = 1/4;  mean 1/4
    ("triplet", {"positive": "closest", "margin": 1}, F(1, 4)),
    # triplet, hardest, α = 3: A: [4-2]+[4-1]+[4-4] = 5; B: [7-4]+[7-8]+[7-1] = 3+0+6 = 9;  mean 7
    ("triplet", {"margin": 3}, F(7)),
    # lazy triplet, hardest, α = 1/2: A: max(0, 1/2, 0) = 1/2; B: max(1/2, 0, 7/2) = 7/2;  mean 2
    ("lazy_triplet", {}, F(2)),
    # lazy triplet, closest, α = 1: A: 1/4; B: 1/4;  mean 1/4
    ("lazy_triplet", {"positive": "closest", "margin": 1}, F(1, 4)),
    # quadruplet, hardest, α = 1/2, β = 1/5:
    #   A: triplet 1/2 + [6/5-2]+ + [6/5-1]+ + [6/5-8]+ = 1/2 + 1/5 = 7/10
    #   B: triplet 4   + [21/5-2]+ + [21/5-2]+ + [21/5-5]+ = 4 + 11/5 + 11/5 = 42/5;  mean 91/20
    ("quadruplet", {}, F(91, 20)),
    # quadruplet, hardest, β = 3/5: A: 1/2 + [8/5-1]+ = 1/2 + 3/5 = 11/10;
    #                                B: 4 + 2·[23/5-2]+ + [23/5-5]+ = 4 + 26/5 = 46/5;  mean 103/20
    ("quadruplet", {"second_margin": 0.6}, F(103, 20)),
    # quadruplet, closest, α = β = 1: A: triplet 1/4 + [5/4-2, 5/4-1, 5/4-8]+ = 1/4 + 1/4 = 1/2
    #                                  B: triplet 1/4 + [5/4-2, 5/4-2, 5/4-5]+ = 1/4;  mean 3/8
    ("quadruplet", {"positive": "closest", "margin": 1, "second_margin": 1}, F(3, 8)),
    # lazy quadruplet, hardest, α = 1/2, β = 1/5: A: 1/2 + max(0, 1/5, 0) = 7/10;
    #                                              B: 7/2 + max(11/5, 11/5, 0) = 57/10;  mean 16/5
    ("lazy_quadruplet", {}, F(16, 5)),
    # lazy quadruplet, hardest, β = 3/5: A: 1/2 + 3/5 = 11/10; B: 7/2 + 13/5 = 61/10;  mean 18/5
    ("lazy_quadruplet", {"second_margin": 0.6}, F(18, 5)),
    # lazy quadruplet, closest, α = β = 1: A: 1/4 + 1/4 = 1/2; B: 1/4 + 0 = 1/4;  mean 3/8
    ("lazy_quadruplet", {"positive": "closest", "margin": 1, "second_margin": 1}, F(3, 8)),
    # HPHN, γ = 1/2: A: d_hn = min(min(2,1,4), min(2,1,8)) = 1, [1/2 + 1 - 1]+ = 1/2
    #                B: d_hn = min(min(4,8,1), min(2,2,5)) = 1, [1/2 + 4 - 1]+ = 7/2;  mean 2
    ("hphn_quadruplet", {}, F(2)),
    # HPHN, γ = 2: A: [2 + 1 - 1]+ = 2; B: [2 + 4 - 1]+ = 5;  mean 7/2
    ("hphn_quadruplet", {"margin": 2}, F(7, 2)),
    # HPHN, closest, γ = 1: A: [1 + 1/4 - 1]+ = 1/4; B: [1 + 1/4 - 1]+ = 1/4;  mean 1/4
    ("hphn_quadruplet", {"positive": "closest", "margin": 1}, F(1, 4)),
])
def test_loss_values_computed_by_hand(name, params, expected):
    assert value(name, **params) == pytest.approx(float(expected), abs=1e-12)


def test_defaults_are_the_papers_margins_and_the_hardest_positive():
    # α = 0.5 and β = 0.2 by default: the defaults equal the explicit values
    assert value("lazy_quadruplet") == value("lazy_quadruplet", margin=0.5, second_margin=0.2,
                                             positive="hardest")
    assert value("hphn_quadruplet") == value("hphn_quadruplet", margin=0.5, positive="hardest")


def hphn_case(other):
    # q = (0, 0), one positive (1, 0): d_p = 1; negatives (2, 0), (0, 2): d(q, n) = 4, 4
    q = torch.tensor([[0.0, 0.0]])
    pos = torch.tensor([[[1.0, 0.0]]])
    neg = torch.tensor([[[2.0, 0.0], [0.0, 2.0]]], requires_grad=True)
    o = torch.tensor([other], requires_grad=True)
    return q, pos, neg, o


def test_hphn_picks_the_other_negative_term_when_it_is_harder():
    q, pos, neg, o = hphn_case([2.0, 1.0])
    # d(n*, n) = (0+1, 4+1) = 1, 5: min 1 < min d(q, n) = 4, so d_hn = 1 and the loss is
    # [1/2 + 1 - 1]+ = 1/2 (the query term alone would give [1/2 + 1 - 4]+ = 0)
    loss = build_loss("hphn_quadruplet")(q, pos, neg, o)
    assert loss.item() == pytest.approx(0.5)
    loss.backward()
    # only the chosen pair (n*, n_1) gets a gradient: d/dn* of -(n* - n_1)^2 = -2 (n* - n_1) = (0, -2)
    assert o.grad.tolist() == [[0.0, -2.0]]
    assert neg.grad.tolist() == [[[0.0, 2.0], [0.0, 0.0]]]


def test_hphn_picks_the_query_term_when_it_is_harder():
    q, pos, neg, o = hphn_case([5.0, 5.0])
    # d(n*, n) = 9+25, 25+9 = 34, 34 > 4: d_hn = 4; with γ = 4: [4 + 1 - 4]+ = 1
    loss = build_loss("hphn_quadruplet", margin=4)(q, pos, neg, o)
    assert loss.item() == pytest.approx(1.0)
    loss.backward()
    assert o.grad.tolist() == [[0.0, 0.0]]  # the n* term was not chosen
    # the tie between n_1 and n_2 goes to the first (torch.min returns the first minimum):
    # d/dn_1 of -(n_1 - q)^2 = -2 (n_1 - q) = (-4, 0)
    assert neg.grad.tolist() == [[[-4.0, 0.0], [0.0, 0.0]]]


def test_build_loss_accepts_an_unregistered_callable():
    def mean_positive_distance(q, pos, neg, other):
        return ((pos - q.unsqueeze(1)) ** 2).sum(-1).mean()

    loss = build_loss(mean_positive_distance)
    assert loss is mean_positive_distance
    # A: (1 + 1/4) / 2 = 5/8, B: (1/4 + 4) / 2 = 17/8;  mean 11/8
    assert float(loss(*batch())) == pytest.approx(11 / 8)
    with pytest.raises(PrbenchError, match="callable"):
        build_loss(mean_positive_distance, margin=0.3)


def test_bad_names_and_parameters_are_user_errors():
    with pytest.raises(UnknownNameError, match="did you mean 'triplet'"):
        build_loss("triplett")
    with pytest.raises(PrbenchError, match="takes no parameter 'second_margin'; it takes margin, positive"):
        build_loss("hphn_quadruplet", second_margin=0.2)
    with pytest.raises(PrbenchError, match="positive must be one of hardest, closest"):
        build_loss("triplet", positive="easiest")
    with pytest.raises(PrbenchError, match="margin must be a number"):
        build_loss("quadruplet", margin="big")
    # None drops out, so an unset option keeps the default
    assert value("triplet", margin=None) == value("triplet")


def test_shape_mismatch_is_reported():
    q, pos, neg, other = batch()
    with pytest.raises(ValueError, match="batch sizes differ"):
        build_loss("triplet")(q[:1], pos, neg, other)
    with pytest.raises(ValueError, match="losses take query"):
        build_loss("triplet")(q, pos[:, 0], neg, other)
