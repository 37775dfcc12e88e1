"""What classify's rewrite of a session replaces: earlier annotations, their provenance, the model card.

The rewriting itself is the file layer's (`session.rewrite.Rewriter`)."""

from __future__ import annotations

from etouch_tools import wellknown as wk
from etouch_tools.session.rewrite import RewriteRules

MODEL_CARD_ATTACHMENT = "model.json"
OLD_MODEL_CARD_ATTACHMENTS = frozenset({MODEL_CARD_ATTACHMENT, "model_card.json"})  # replaced on re-classify

CLASSIFY_RULES = RewriteRules(
    tool="classify", drop_topics=frozenset(wk.ANNOTATED_TOPICS) | frozenset(wk.LEGACY_TOPICS),  # format 1's too
    drop_metadata=frozenset({wk.METADATA_PROVENANCE}),  # describes the annotations being replaced
    drop_attachments=OLD_MODEL_CARD_ATTACHMENTS,
)

__all__ = ["CLASSIFY_RULES", "MODEL_CARD_ATTACHMENT", "OLD_MODEL_CARD_ATTACHMENTS"]
