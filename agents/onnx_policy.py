"""A trained follower as ONNX: exported with its normalization, run without torch.

``export_onnx(policy, file)`` writes the whole deterministic policy of a
trained ``ppo`` agent as one ONNX graph: the observation normalization of
training (``(obs - mean) / sqrt(var + eps)``, clipped), the actor network
(``tanh`` hidden layers, a linear output), the output bounded to ``[-1, 1]``
and mapped affinely onto the input limits (22), then clipped to them. An agent
with ``feedforward`` adds the output in half-ranges to the observation's
reference velocities instead; one with ``zero_error`` runs the hidden layers
twice, on the normalized observation and on it with the error entries zeroed,
and feeds their difference to the output layer (as training did). A
robot runs it with onnxruntime (``OnnxPolicy``, or
``formation_env.agents.load_policy("FILE.onnx")``): no torch, no stable-baselines3, and
nothing in the file is executed but the graph's operators, which must be
those of a feed-forward network (``ALLOWED_OPERATORS``: no control flow, no
operator that makes tensors of any size), checked with onnx when the file is
loaded; the output's shape is checked on every run.

A ``ppo-residual`` agent adds the RH-LF law to the network's output; the
graph does not hold that law, so it is refused (which kinds export is the
table ``agents.kinds.KINDS``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from formation_env.actions import ActionMap
from formation_env.extras import require
from formation_env.model.unicycle import PAPER_LIMITS, FloatArray, InputLimits
from formation_env.policy import ArrayPolicy
from formation_env.storage.files import atomic_path
from formation_env.storage.reading import read_bytes, shorten

from .network import MAX_WEIGHTS_BYTES
from .policy import ERROR_ENTRIES

OPSET = 17
"""The ONNX operator set of the exported graph."""

INPUT, OUTPUT = "observation", "action"
"""The graph's input ``(N, 5)`` float32 and output ``(N, 2)`` float32."""


def export_onnx(
    policy: Any, path: str | Path, limits: InputLimits = PAPER_LIMITS
) -> Path:
    """Write a trained ``ppo`` policy (``load_policy``) as an ONNX file.

    Args:
        policy: A loaded trained agent: its ``actor`` (``agents.network``)
            and its ``head`` (normalization and output map,
            ``agents.policy``).
        path: The ``.onnx`` file to write (atomically).
        limits: The input limits (22) the actions are mapped onto.

    Raises:
        ValueError: the agent is not a ``ppo`` agent (a residual one adds a
            law the graph does not hold), has a ``history`` (its memory is
            not in the graph yet) or has no actor network.
        ImportError: onnx is not installed (the onnx extra).
    """
    require("onnx", "onnx", what="formation export --onnx")
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    head, actor = getattr(policy, "head", None), getattr(policy, "actor", None)
    if head is None or actor is None:
        raise ValueError(
            f"{policy!r} is not a trained PPO agent "
            "(formation_env.agents.load_policy): it has no actor network to export"
        )
    if head.kind != "ppo":
        raise ValueError(
            f"only ppo agents can be exported to ONNX; this one is {head.kind!r}, "
            "which adds the RH-LF law to the network's output (not in the graph)"
        )
    if getattr(head, "history", 0):
        raise ValueError(
            f"a history agent (history {head.history}: it remembers its last "
            "observations and commands) does not export to ONNX yet: the graph "
            "is stateless; run it with formation_env.agents.load_policy (torch)"
        )
    mean = np.asarray(head.obs_mean, dtype=np.float64)
    std = np.sqrt(np.asarray(head.obs_var, dtype=np.float64) + head.epsilon)
    action_map = ActionMap.for_limits([limits], normalized=True)
    constants = {
        "mean": mean,
        "std": std,
        "clip_low": np.full(5, -head.clip_obs),
        "clip_high": np.full(5, head.clip_obs),
        "one_low": -np.ones(2),
        "one_high": np.ones(2),
        "half": action_map.half_range[0],
        "error_mask": np.array([0.0] * ERROR_ENTRIES + [1.0] * (5 - ERROR_ENTRIES)),
        "centre": action_map.centre[0],
        "low": limits.low,
        "high": limits.high,
    }
    initializers = [
        numpy_helper.from_array(np.asarray(v, dtype=np.float32), name=k)
        for k, v in constants.items()
    ]
    nodes = [
        helper.make_node("Sub", [INPUT, "mean"], ["centred"]),
        helper.make_node("Div", ["centred", "std"], ["scaled"]),
        helper.make_node("Max", ["scaled", "clip_low"], ["floored"]),
        helper.make_node("Min", ["floored", "clip_high"], ["x0"]),
    ]
    layers = list(zip(actor.weights, actor.biases, strict=True))
    for i, (weight, bias) in enumerate(layers):
        initializers.append(numpy_helper.from_array(_array(weight), name=f"w{i}"))
        initializers.append(numpy_helper.from_array(_array(bias), name=f"b{i}"))

    def hidden(x: str, prefix: str) -> str:
        for i in range(len(layers) - 1):
            linear, out = f"{prefix}linear{i}", f"{prefix}x{i + 1}"
            nodes.append(
                helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], [linear], transB=1)
            )
            nodes.append(helper.make_node("Tanh", [linear], [out]))
            x = out
        return x

    latent = hidden("x0", "")
    if head.zero_error:
        nodes.append(helper.make_node("Mul", ["x0", "error_mask"], ["baseline"]))
        nodes.append(
            helper.make_node("Sub", [latent, hidden("baseline", "base_")], ["latent"])
        )
        latent = "latent"
    last = len(layers) - 1
    nodes.append(
        helper.make_node(
            "Gemm", [latent, f"w{last}", f"b{last}"], [f"linear{last}"], transB=1
        )
    )
    if head.feedforward:
        for name, value in (
            ("ref_start", [ERROR_ENTRIES]),
            ("ref_end", [5]),
            ("ref_axis", [1]),
        ):
            initializers.append(
                numpy_helper.from_array(np.array(value, dtype=np.int64), name=name)
            )
        nodes.append(
            helper.make_node(
                "Slice", [INPUT, "ref_start", "ref_end", "ref_axis"], ["reference"]
            )
        )
    base = "reference" if head.feedforward else "centre"
    nodes += [
        helper.make_node("Max", [f"linear{last}", "one_low"], ["out_floored"]),
        helper.make_node("Min", ["out_floored", "one_high"], ["bounded"]),
        helper.make_node("Mul", ["bounded", "half"], ["scaled_action"]),
        helper.make_node("Add", ["scaled_action", base], ["physical"]),
        helper.make_node("Max", ["physical", "low"], ["physical_floored"]),
        helper.make_node("Min", ["physical_floored", "high"], [OUTPUT]),
    ]
    graph = helper.make_graph(
        nodes,
        "formation_env_follower",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", 5])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["N", 2])],
        initializers,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="formation_env",
        doc_string=(
            "obs (N, 5) [x_e, y_e, theta_e, v_r, omega_r] -> action (N, 2) "
            "[v, omega] inside the input limits (22)"
        ),
    )
    model.ir_version = min(model.ir_version, 9)  # readable by onnxruntime >= 1.16
    onnx.checker.check_model(model)
    out = Path(path)
    with atomic_path(out) as tmp:
        tmp.write_bytes(model.SerializeToString())
    return out


def _array(tensor: Any) -> np.ndarray:
    """A weight as a float32 numpy array (a torch tensor or an array)."""
    detach = getattr(tensor, "detach", None)
    value = detach().cpu().numpy() if callable(detach) else tensor
    return np.ascontiguousarray(np.asarray(value, dtype=np.float32))


ALLOWED_OPERATORS = frozenset(
    {
        "Abs",
        "Add",
        "Cast",
        "Clip",
        "Concat",
        "Constant",
        "Cos",
        "Div",
        "Elu",
        "Exp",
        "Flatten",
        "Gather",
        "Gemm",
        "HardSigmoid",
        "Identity",
        "LeakyRelu",
        "Log",
        "MatMul",
        "Max",
        "Min",
        "Mul",
        "Neg",
        "Relu",
        "Reshape",
        "Selu",
        "Shape",
        "Sigmoid",
        "Sin",
        "Slice",
        "Softplus",
        "Softsign",
        "Sqrt",
        "Squeeze",
        "Sub",
        "Tanh",
        "Transpose",
        "Unsqueeze",
    }
)
"""The operators an ONNX policy may use (the default ``ai.onnx`` domain): the
arithmetic, activations and reshaping of an MLP. Each does work bounded by
the sizes of its inputs; control flow (``Loop``, ``If``, ``Scan``: a graph
that runs for ever), operators that make tensors of any size (``Expand``,
``Tile``, ``ConstantOfShape``, ``Range``, ``Pad``, ``Resize``), custom domains
and model-local functions are refused."""

PROBE = np.array(
    [[0.1, -0.2, 0.3, 0.3, 0.0], [2.0, 1.0, -3.0, 0.5, 0.4], [0.0, 0.0, 0.0, 0.0, 0.0]]
)
"""Observations a graph is run on when loaded, to check its output's shape."""


def check_graph(data: bytes, file: Path) -> None:
    """Refuse an ONNX model that is not a plain feed-forward graph.

    Every node of the graph must be one of ``ALLOWED_OPERATORS`` in the
    default domain (no subgraph, hence no control flow), the model must
    have no local functions and no tensor may keep its data outside the
    file (external data).

    Raises:
        ValueError: naming the file and what is not allowed.
    """
    import onnx
    from onnx.external_data_helper import uses_external_data

    try:
        model = onnx.load_model_from_string(data)
    except Exception as error:  # protobuf raises its own kinds
        raise ValueError(f"{file} is not a valid ONNX model: {error}") from None
    if len(model.functions):
        raise ValueError(
            f"{file}: model-local functions are not allowed in an ONNX policy"
        )
    graph = model.graph
    tensors = list(graph.initializer) + [t.values for t in graph.sparse_initializer]
    for node in graph.node:
        if node.domain not in ("", "ai.onnx") or node.op_type not in ALLOWED_OPERATORS:
            where = f"{node.domain}:" if node.domain else ""
            raise ValueError(
                f"{file}: the operator {where}{node.op_type} is not allowed in an "
                "ONNX policy (control flow, unbounded sizes or custom operators); "
                f"allowed: {', '.join(sorted(ALLOWED_OPERATORS))}"
            )
        tensors += [a.t for a in node.attribute if a.HasField("t")]
        tensors += [
            a.sparse_tensor.values
            for a in node.attribute
            if a.HasField("sparse_tensor")
        ]
    for tensor in tensors:
        if uses_external_data(tensor):
            raise ValueError(
                f"{file}: the tensor {tensor.name!r} keeps its data in another "
                "file (external data), which an ONNX policy may not read"
            )


def _onnx_error(error: Exception) -> str:
    """The first line of an onnxruntime error, shortened."""
    lines = str(error).strip().splitlines() or [type(error).__name__]
    return lines[0][:300]


class OnnxPolicy(ArrayPolicy):
    """An exported follower, run with onnxruntime (the common policy interface).

    ``act`` on arrays; the PettingZoo dict form and ``reset`` are
    ``ArrayPolicy``'s. The file is read once (a regular file of at most
    ``agents.network.MAX_WEIGHTS_BYTES``), its graph checked
    (``check_graph``: no control flow) and run on ``PROBE``: its output
    must be ``(N, 2)`` float32 for ``N`` observations, as at every later
    ``act``.

    Args:
        path: The ``.onnx`` file of ``export_onnx``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not an exported follower.
        ImportError: onnx or onnxruntime is not installed (the onnx extra).
    """

    def __init__(self, path: str | Path) -> None:
        require("onnx", "onnx", "onnxruntime", what="an ONNX policy")
        import onnxruntime

        file = Path(path)
        if not file.exists():  # a FIFO or device is refused by read_bytes
            raise FileNotFoundError(f"no ONNX policy at {str(path)!r}")
        data = read_bytes(file, "ONNX policy", MAX_WEIGHTS_BYTES)
        check_graph(data, file)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        try:
            self._session = onnxruntime.InferenceSession(
                data, options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own kinds
            raise ValueError(
                f"{file} is not a valid ONNX model: {_onnx_error(error)}"
            ) from None
        inputs = [(i.name, i.shape) for i in self._session.get_inputs()]
        outputs = [(o.name, o.shape) for o in self._session.get_outputs()]
        if [n for n, _ in inputs] != [INPUT] or [n for n, _ in outputs] != [OUTPUT]:
            raise ValueError(
                f"{file} is not an exported follower: it needs one input "
                f"{INPUT!r} (N, 5) and one output {OUTPUT!r} (N, 2), got inputs "
                f"{shorten(inputs)} and outputs {shorten(outputs)}"
            )
        self.path = str(file)
        self.name = file.stem
        for rows in (1, len(PROBE)):
            self._run(PROBE[:rows].astype(np.float32))

    def _run(self, flat: np.ndarray) -> np.ndarray:
        """The graph's actions ``(N, 2)`` for ``(N, 5)`` float32 observations.

        Raises:
            ValueError: onnxruntime fails, or the output is not ``(N, 2)``
                float32 (never reshaped into it).
        """
        try:
            (action,) = self._session.run([OUTPUT], {INPUT: flat})
        except Exception as error:  # onnxruntime raises its own kinds
            raise ValueError(
                f"{self.path}: onnxruntime failed on {len(flat)} observations: "
                f"{_onnx_error(error)}"
            ) from None
        action = np.asarray(action)
        if action.shape != (len(flat), 2) or action.dtype != np.float32:
            raise ValueError(
                f"{self.path}: the output {OUTPUT!r} must be float32 of shape "
                f"(N, 2) for N observations, got {action.dtype} {action.shape} for "
                f"N = {len(flat)}"
            )
        return action

    def act(self, obs: Any) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)``."""
        array = np.asarray(obs, dtype=np.float64)
        if array.shape[-1:] != (5,):
            raise ValueError(
                f"observations must have shape (..., 5), got {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise ValueError(f"observations must be finite, got {shorten(array)}")
        flat = array.reshape(-1, 5).astype(np.float32)
        action = self._run(flat)
        return action.astype(np.float64).reshape(array.shape[:-1] + (2,))

    def __repr__(self) -> str:
        return f"OnnxPolicy({self.path!r})"


def load_onnx_policy(path: str | Path) -> OnnxPolicy:
    """The exported follower in ``path`` (``load_policy`` of a ``.onnx`` file)."""
    return OnnxPolicy(path)
