"""Training's options under the Reinforcement Learning Toolbox's names: training, evaluation, validation.

| toolbox object                      | dataclass               |
| ----------------------------------- | ----------------------- |
| ``rlTrainingOptions``               | :class:`TrainingOptions` |
| ``rlEvaluator``                     | :class:`EvaluatorOptions` |
| ``rlSimulationOptions``             | :class:`SimulationOptions` |

Fields are declared as the agents' options are (:mod:`rl_hil.agents.option_fields`), so a config
may use the toolbox's names or the snake_case field names; defaults are the toolbox's. A training
run's config (:class:`rl_hil.training.config.TrainConfig`) holds one of each.
"""

from __future__ import annotations

import copy
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rl_hil.agents.option_fields import canonical_choice, option, qualified, require_bool, require_number
from rl_hil.config.checks import ConfigError, require_int

STOP_TRAINING_CRITERIA = (
    "AverageSteps",
    "AverageReward",
    "EpisodeReward",
    "GlobalStepCount",
    "EpisodeCount",
    "EvaluationStatistic",
    "None",
)
SAVE_AGENT_CRITERIA = STOP_TRAINING_CRITERIA
PLOTS = ("training-progress", "none")


@dataclass(frozen=True)
class TrainingOptions:
    """``rlTrainingOptions``. Criteria compare with ≥ against their value; averages use the window."""

    max_episodes: int = option(500, toolbox="MaxEpisodes", doc="training stops after this many episodes")
    max_steps_per_episode: int = option(
        500, toolbox="MaxStepsPerEpisode", doc="an episode is cut after this many steps if the env has not ended it"
    )
    score_averaging_window_length: int = option(
        5, toolbox="ScoreAveragingWindowLength", doc="episodes in the running averages (AverageReward, AverageSteps)"
    )
    stop_training_criteria: str = option(
        "AverageSteps",
        toolbox="StopTrainingCriteria",
        doc="AverageSteps | AverageReward | EpisodeReward | GlobalStepCount | EpisodeCount | EvaluationStatistic | None",
    )
    stop_training_value: float = option(
        500.0, toolbox="StopTrainingValue", doc="training stops when the criterion's statistic ≥ this"
    )
    save_agent_criteria: str = option(
        "None",
        toolbox="SaveAgentCriteria",
        doc="same choices; the agent is saved whenever its statistic ≥ SaveAgentValue",
    )
    save_agent_value: float | None = option(
        None, toolbox="SaveAgentValue", doc="threshold of SaveAgentCriteria (null when the criterion is None)"
    )
    save_agent_directory: str = option(
        "savedAgents", toolbox="SaveAgentDirectory", doc="where saved agents go (relative to the run's output_dir)"
    )
    verbose: bool = option(False, toolbox="Verbose", doc="print a line per episode")
    plots: str = option("training-progress", toolbox="Plots", doc="training-progress (Episode Manager figure) | none")
    num_environments: int = option(
        1,
        toolbox=None,
        doc="rl_hil: environments stepped together in this process, actions for all in one forward pass "
        "(the toolbox's UseParallel in spirit, without workers); episodes of all of them count",
    )
    max_wall_time_s: float | None = option(
        None,
        toolbox=None,
        doc="rl_hil: training stops (status max_wall_time) at the first episode end after this much wall time "
        "[s] since training began, a resumed run's earlier time included; null: no limit",
    )

    def __post_init__(self) -> None:
        require_int(self, "max_episodes", minimum=1)
        require_int(self, "max_steps_per_episode", minimum=1)
        require_int(self, "score_averaging_window_length", minimum=1)
        require_int(self, "num_environments", minimum=1)
        canonical_choice(self, "stop_training_criteria", STOP_TRAINING_CRITERIA)
        canonical_choice(self, "save_agent_criteria", SAVE_AGENT_CRITERIA)
        canonical_choice(self, "plots", PLOTS)
        require_number(self, "stop_training_value", allow_inf=True)
        if self.max_wall_time_s is not None and require_number(self, "max_wall_time_s") <= 0:
            raise ConfigError(f"{qualified(self, 'max_wall_time_s')} must be > 0 or null, got {self.max_wall_time_s!r}")
        if self.save_agent_value is not None:
            require_number(self, "save_agent_value", allow_inf=True)
        elif self.save_agent_criteria != "None":
            raise ConfigError(
                f"{type(self).__name__}.save_agent_value must be a number when save_agent_criteria is "
                f"{self.save_agent_criteria!r}"
            )
        if not isinstance(self.save_agent_directory, str) or not self.save_agent_directory:
            raise ConfigError(f"{qualified(self, 'save_agent_directory')} must be a non-empty path string")
        require_bool(self, "verbose")


EVALUATION_STATISTICS = (
    "MeanEpisodeReward",
    "MedianEpisodeReward",
    "MaxEpisodeReward",
    "MinEpisodeReward",
    "SwingUpSuccesses",
)
SWING_UP_ENV_ID = "rl_hil/QubeSwingUp-v0"


@dataclass(frozen=True)
class EvaluatorOptions:
    """``rlEvaluator``: greedy evaluation episodes during training.

    Every ``EvaluationFrequency`` training episodes (or ``evaluation_every_steps`` env steps) the
    trainer runs ``NumEpisodes`` episodes of the greedy policy (no exploration noise, nothing stored,
    no update) with env seeds ``RandomSeeds``, ``RandomSeeds + 1``, …, and reduces their rewards to the EvaluationStatistic that the
    ``EvaluationStatistic`` criteria of the training options compare. The rl_hil fields let the
    evaluation episodes differ from training ones (longer, other starts), e.g. to match validation.
    """

    evaluation_frequency: int = option(100, toolbox="EvaluationFrequency", doc="training episodes between evaluations")
    evaluation_every_steps: int | None = option(
        None,
        toolbox=None,
        doc="rl_hil: env steps (of all environments together) between evaluations, at the first episode end "
        "past each multiple; replaces EvaluationFrequency when set (with N environments and episodes that "
        "end early, an episode count evaluates far more often than its steps suggest)",
    )
    num_episodes: int = option(10, toolbox="NumEpisodes", doc="greedy episodes per evaluation")
    consecutive_evaluations: int = option(
        1,
        toolbox=None,
        doc="rl_hil: the EvaluationStatistic criteria compare the lowest statistic of the last this-many "
        "evaluations (1: the last one, the toolbox's rule), so training stops on a success that held, "
        "not on one evaluation a policy passed on its way",
    )
    evaluation_statistic_type: str = option(
        "MeanEpisodeReward",
        toolbox="EvaluationStatisticType",
        doc="MeanEpisodeReward | MedianEpisodeReward | MaxEpisodeReward | MinEpisodeReward | SwingUpSuccesses "
        "(rl_hil, QUBE swing-up only: how many of the NumEpisodes starts, hanging, are upright within "
        "upright_within_s and held to the end of the episode with the arm inside ±150°)",
    )
    random_seeds: int = option(
        1000, toolbox="RandomSeeds", doc="env seed of the first evaluation episode (the others count up)"
    )
    max_steps_per_episode: int | None = option(
        None, toolbox=None, doc="rl_hil: steps per evaluation episode (null: the training MaxStepsPerEpisode)"
    )
    env_config: dict[str, Any] = option(
        toolbox=None, doc="rl_hil: env config entries that replace the training env's for evaluation", factory=dict
    )
    upright_within_s: float = option(
        5.0, toolbox=None, doc="rl_hil: SwingUpSuccesses' deadline [s] for the final upright stretch to begin"
    )

    def __post_init__(self) -> None:
        require_int(self, "evaluation_frequency", minimum=1)
        if self.evaluation_every_steps is not None:
            require_int(self, "evaluation_every_steps", minimum=1)
        require_int(self, "num_episodes", minimum=1)
        require_int(self, "consecutive_evaluations", minimum=1)
        require_int(self, "random_seeds", minimum=0)
        if self.max_steps_per_episode is not None:
            require_int(self, "max_steps_per_episode", minimum=1)
        canonical_choice(self, "evaluation_statistic_type", EVALUATION_STATISTICS)
        if require_number(self, "upright_within_s") <= 0:
            raise ConfigError(f"{qualified(self, 'upright_within_s')} must be > 0, got {self.upright_within_s!r}")
        if not isinstance(self.env_config, Mapping):
            raise ConfigError(f"{qualified(self, 'env_config')} must be a mapping, got {self.env_config!r}")
        object.__setattr__(self, "env_config", copy.deepcopy(dict(self.env_config)))

    def statistic(self, rewards: Sequence[float]) -> float:
        """The EvaluationStatistic of one evaluation's episode rewards."""
        values = [float(r) for r in rewards]
        if not values:
            raise ValueError("an evaluation needs at least one episode reward")
        if self.evaluation_statistic_type == "SwingUpSuccesses":
            raise ValueError(
                "SwingUpSuccesses counts successful starts (rl_hil.evaluation.swingup_trials), not rewards"
            )
        reduce = {"Mean": statistics.fmean, "Median": statistics.median, "Max": max, "Min": min}
        return float(reduce[self.evaluation_statistic_type.removesuffix("EpisodeReward")](values))


@dataclass(frozen=True)
class SimulationOptions:
    """``rlSimulationOptions``: validation runs of a trained policy."""

    max_steps: int = option(500, toolbox="MaxSteps", doc="steps per simulation")
    number_of_simulations: int = option(1, toolbox="NumSimulations", doc="simulations to run")

    def __post_init__(self) -> None:
        require_int(self, "max_steps", minimum=1)
        require_int(self, "number_of_simulations", minimum=1)


__all__ = [
    "EVALUATION_STATISTICS",
    "PLOTS",
    "SAVE_AGENT_CRITERIA",
    "STOP_TRAINING_CRITERIA",
    "SWING_UP_ENV_ID",
    "EvaluatorOptions",
    "SimulationOptions",
    "TrainingOptions",
]
