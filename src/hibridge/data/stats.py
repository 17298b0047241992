"""Summary counts of a dataset: what ``hibridge stats`` prints, available to library users."""

from __future__ import annotations

from dataclasses import dataclass

from hibridge.data.schema import Dataset
from hibridge.taxonomy import ALL, JOINT_CLASSES, behaviour_index


@dataclass(frozen=True, slots=True)
class DatasetStats:
    """Counts that tell whether a dataset is usable for training (and how imbalanced it is)."""

    conversations: int
    turns: int
    robot_turns: int
    #: robot turns whose act and addressee are known (they carry a behaviour label)
    labelled_robot_turns: int
    #: joint class name -> count, in ``JOINT_CLASSES`` order
    class_counts: dict[str, int]
    estimated_timing: int

    @property
    def speak_ratio(self) -> float:
        """Share of decision points whose label is speak (= robot turns / turns)."""
        return self.robot_turns / self.turns if self.turns else 0.0

    def to_dict(self) -> dict[str, object]:
        return {"conversations": self.conversations, "turns": self.turns,
                "robot_turns": self.robot_turns, "speak_ratio": self.speak_ratio,
                "labelled_robot_turns": self.labelled_robot_turns,
                "class_counts": dict(self.class_counts),
                "estimated_timing_conversations": self.estimated_timing}


def dataset_stats(dataset: Dataset) -> DatasetStats:
    """Count conversations, turns, robot turns and the 10 joint behaviour classes."""
    counts = dict.fromkeys(JOINT_CLASSES, 0)
    robot_turns = 0
    for conv in dataset.conversations:
        for t in conv.turns:
            if t.speaker != conv.robot:
                continue
            robot_turns += 1
            if t.addressee is not None:
                counts[JOINT_CLASSES[behaviour_index(t.dialogue_act, t.addressee == ALL)]] += 1
    return DatasetStats(
        conversations=len(dataset.conversations), turns=dataset.n_turns, robot_turns=robot_turns,
        labelled_robot_turns=sum(counts.values()), class_counts=counts,
        estimated_timing=sum(1 for c in dataset.conversations if c.timing == "estimated"))
