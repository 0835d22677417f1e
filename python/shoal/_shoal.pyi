"""Type stubs of the native module ``shoal._shoal`` (the public API is ``shoal``)."""

from typing import Any, Dict, List, Optional, Sequence, Tuple

class InputError(ValueError):
    """Bad input (a file, key or value named in the message); nothing was run or written."""

class Diverged(RuntimeError):
    """A vehicle diverged."""

    agent: int
    t_s: float
    quantity: Optional[str]
    value: Optional[float]
    result: Any

class RunFailed(RuntimeError):
    """A run could not complete; the outputs so far are kept."""

HOSTS: bool
GROUPS: List[str]

def run(
    topology: str,
    *,
    scenario: Optional[str] = ...,
    duration_s: Optional[float] = ...,
    seed: Optional[int] = ...,
    set: Optional[Dict[str, Any]] = ...,
    mode: str = ...,
    weights: Optional[str] = ...,
    kill: Sequence[Tuple[int, float]] = ...,
    backend: str = ...,
    out: Optional[str] = ...,
    figures: bool = ...,
    agent: int = ...,
    mcap: bool = ...,
    agent_bin: Optional[str] = ...,
    iox_prefix: Optional[str] = ...,
    iox_root: Optional[str] = ...,
    step_timeout_s: float = ...,
    hosts: Optional[str] = ...,
    key_file: Optional[str] = ...,
    encrypt: bool = ...,
    link_auth: bool = ...,
) -> Dict[str, Any]: ...
def load(dir: str) -> Dict[str, Any]: ...
def sweep(
    file: str,
    *,
    out: Optional[str] = ...,
    jobs: Optional[int] = ...,
    resume: bool = ...,
    fresh: bool = ...,
    backend: str = ...,
    agent_bin: Optional[str] = ...,
    iox_prefix: Optional[str] = ...,
    iox_root: Optional[str] = ...,
    step_timeout_s: float = ...,
) -> str: ...
def sweep_pending(
    file: str, *, out: Optional[str] = ..., resume: bool = ..., fresh: bool = ...
) -> Tuple[str, List[int]]: ...
def sweep_point(
    file: str,
    out: str,
    index: int,
    *,
    backend: str = ...,
    agent_bin: Optional[str] = ...,
    iox_prefix: Optional[str] = ...,
    iox_root: Optional[str] = ...,
    step_timeout_s: float = ...,
) -> str: ...
def sweep_collect(file: str, out: str) -> str: ...
def agent_main(argv: List[str]) -> int: ...

class NativeSim:
    def __init__(
        self,
        topology: str,
        *,
        scenario: Optional[str] = ...,
        duration_s: Optional[float] = ...,
        seed: Optional[int] = ...,
        set: Optional[Dict[str, Any]] = ...,
        mode: str = ...,
        weights: Optional[str] = ...,
        external: Sequence[int] = ...,
        residual: bool = ...,
    ) -> None: ...
    def step(self, n: int, tau: Sequence[Tuple[int, Tuple[float, float, float]]]) -> None: ...
    def kill(self, id: int) -> None: ...
    def state(self) -> Dict[str, Any]: ...
    def finish(self) -> Dict[str, Any]: ...
    def tau_limits(self) -> List[Optional[Tuple[float, float, float]]]: ...
    @property
    def steps_left(self) -> int: ...
    @property
    def next_step(self) -> int: ...
    @property
    def agents(self) -> int: ...
    @property
    def external(self) -> List[int]: ...
    @property
    def dt_s(self) -> float: ...
    @property
    def duration_s(self) -> float: ...
