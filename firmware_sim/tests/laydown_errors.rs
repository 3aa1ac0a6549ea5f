//! Malformed laydowns: each gives an error naming the file, the field and the reason.

use firmware_sim::laydown::{Laydown, LaydownError};
use firmware_sim::world::MapId;

const SRC: &str = "bad.toml";

/// A valid 3s_vs_5z laydown with `stalkers` and `zealots` groups, to be broken by `edit`.
fn base() -> String {
    r#"
map = "3s_vs_5z"
enemy_policy = { attack_move = [9, 16] }

[[groups]]
name = "stalkers"
kind = "stalker"
side = "ally"
count = 3
shared = true
placement = { point = [9, 16] }

[[groups]]
name = "zealots"
kind = "zealot"
side = "enemy"
count = 5
shared = true
placement = { point = [23, 16] }
"#
    .to_string()
}

fn invalid(text: &str) -> (String, String) {
    match Laydown::from_toml_str(text, SRC) {
        Err(e @ LaydownError::Invalid { .. }) => {
            let msg = e.to_string();
            assert!(msg.starts_with("bad.toml: "), "{msg}");
            let LaydownError::Invalid { field, reason, .. } = e else {
                unreachable!()
            };
            (field, reason)
        }
        Err(other) => panic!("expected Invalid, got {other}"),
        Ok(_) => panic!("accepted:\n{text}"),
    }
}

fn expect(text: &str, field: &str, reason_part: &str) {
    let (f, r) = invalid(text);
    assert_eq!(f, field, "reason: {r}");
    assert!(
        r.contains(reason_part),
        "reason {r:?} lacks {reason_part:?}"
    );
}

fn with_zealot_placement(p: &str) -> String {
    base().replace(
        "placement = { point = [23, 16] }",
        &format!("placement = {p}"),
    )
}

#[test]
fn the_base_is_valid() {
    let l = Laydown::from_toml_str(&base(), SRC).unwrap();
    assert_eq!(l.name(), "bad");
    assert_eq!(l.map(), MapId::S3VsZ5);
}

#[test]
fn toml_syntax_error() {
    let e = Laydown::from_toml_str("map = \"3s_vs_5z\nx = ", SRC).unwrap_err();
    assert!(matches!(e, LaydownError::Syntax { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.starts_with("bad.toml: TOML syntax error"), "{msg}");
    assert!(msg.contains("line"), "{msg}");
}

#[test]
fn unknown_map_and_kind() {
    expect(
        &base().replace("3s_vs_5z", "8m"),
        "map",
        "unknown map \"8m\"",
    );
    expect(
        &base().replace("kind = \"zealot\"", "kind = \"marine\""),
        "groups[1].kind",
        "unknown unit kind \"marine\"",
    );
    // A real kind that this map does not have.
    expect(
        &base().replace("kind = \"zealot\"", "kind = \"roach\""),
        "groups[1].kind",
        "has no enemy roach",
    );
}

#[test]
fn wrong_counts() {
    expect(
        &base().replace("count = 3", "count = 2"),
        "groups[0].count",
        "needs 3 ally stalker in total, the laydown places 2",
    );
    let extra = base()
        + r#"
[[groups]]
name = "more"
kind = "zealot"
side = "enemy"
placement = { point = [20, 20] }
"#;
    expect(
        &extra,
        "groups[1].count + groups[2].count",
        "needs 5 enemy zealot in total, the laydown places 6",
    );
    expect(
        &base().replace("count = 3", "count = 0"),
        "groups[0].count",
        "at least 1",
    );
    // A stalker on the wrong side.
    expect(
        &base().replace("side = \"enemy\"", "side = \"ally\""),
        "groups[1].kind",
        "has no ally zealot",
    );
}

#[test]
fn regions_outside_the_map() {
    expect(
        &with_zealot_placement("{ point = [33, 16] }"),
        "groups[1].placement.point",
        "outside the map",
    );
    expect(
        &with_zealot_placement("{ rect = [20, 10, 40, 12] }"),
        "groups[1].placement.rect",
        "outside the map",
    );
    expect(
        &with_zealot_placement("{ disk = [-1, 16, 3] }"),
        "groups[1].placement.disk",
        "outside the map",
    );
    expect(
        &with_zealot_placement("{ choice = [{ point = [1, 1] }, { annulus = [40, 1, 1, 2] }] }"),
        "groups[1].placement.choice[1].annulus",
        "outside the map",
    );
    expect(
        &base().replace("attack_move = [9, 16]", "attack_move = [9, -16]"),
        "enemy_policy.attack_move",
        "outside the map",
    );
}

#[test]
fn inverted_rect_and_bad_radii() {
    expect(
        &with_zealot_placement("{ rect = [20, 10, 18, 12] }"),
        "groups[1].placement.rect",
        "inverted",
    );
    expect(
        &with_zealot_placement("{ disk = [20, 10, -2] }"),
        "groups[1].placement.disk",
        "negative radius",
    );
    expect(
        &with_zealot_placement("{ annulus = [20, 10, 3, 2] }"),
        "groups[1].placement.annulus",
        "r0 = 3 is larger than outer radius r1 = 2",
    );
    expect(
        &with_zealot_placement("{ annulus = [20, 10, -1, 2] }"),
        "groups[1].placement.annulus",
        "negative radius",
    );
    expect(
        &with_zealot_placement("{ rect = [20, 10, 22] }"),
        "groups[1].placement.rect",
        "expected 4 numbers",
    );
}

#[test]
fn choice_problems() {
    expect(
        &with_zealot_placement("{ choice = [] }"),
        "groups[1].placement.choice",
        "empty choice",
    );
    expect(
        &with_zealot_placement("{ choice = [{ point = [1, 1] }], weights = [1, 2] }"),
        "groups[1].placement.weights",
        "2 weights for 1 options",
    );
    expect(
        &with_zealot_placement(
            "{ choice = [{ point = [1, 1] }, { point = [2, 2] }], weights = [1, -2] }",
        ),
        "groups[1].placement.weights[1]",
        "negative weight",
    );
    expect(
        &with_zealot_placement("{ point = [1, 1], rect = [0, 0, 2, 2] }"),
        "groups[1].placement",
        "several shapes",
    );
    expect(
        &with_zealot_placement("{ circle = [1, 1, 2] }"),
        "groups[1].placement.circle",
        "unknown key",
    );
}

#[test]
fn with_references() {
    let unknown = base().replace("placement = { point = [23, 16] }", "with = \"nobody\"");
    expect(&unknown, "groups[1].with", "no group named \"nobody\"");
    let cycle = base()
        .replace("placement = { point = [9, 16] }", "with = \"zealots\"")
        .replace("placement = { point = [23, 16] }", "with = \"stalkers\"");
    expect(
        &cycle,
        "groups[0].with",
        "reference cycle: stalkers -> zealots -> stalkers",
    );
    let own = base().replace("placement = { point = [23, 16] }", "with = \"zealots\"");
    expect(
        &own,
        "groups[1].with",
        "reference cycle: zealots -> zealots",
    );
    let both = base().replace(
        "placement = { point = [23, 16] }",
        "with = \"stalkers\"\nplacement = { point = [23, 16] }",
    );
    expect(&both, "groups[1].with", "remove `placement`");
    // `with` a group whose units are placed independently.
    let indep = base()
        .replace(
            "shared = true\nplacement = { point = [9, 16] }",
            "placement = { disk = [9, 16, 3] }",
        )
        .replace("placement = { point = [23, 16] }", "with = \"stalkers\"");
    expect(&indep, "groups[1].with", "no single point");
    let missing = base().replace("placement = { point = [23, 16] }", "");
    expect(&missing, "groups[1].placement", "missing");
    let dup = base().replace("name = \"zealots\"", "name = \"stalkers\"");
    expect(&dup, "groups[1].name", "duplicate group name");
}

#[test]
fn regions_without_a_free_cell_for_ground_units() {
    // The 1o_2r_vs_4r pit: x 7..=24 at y = 6 is blocked; (16, 16) is inside the pit.
    let lay = |reaper_placement: &str, overlord: &str| {
        format!(
            r#"
map = "1o_2r_vs_4r"
enemy_policy = "guard"
[[groups]]
name = "reapers"
kind = "reaper"
side = "enemy"
count = 4
shared = true
placement = {reaper_placement}
[[groups]]
name = "overlord"
kind = "overlord"
side = "ally"
{overlord}
[[groups]]
name = "roaches"
kind = "roach"
side = "ally"
count = 2
shared = true
placement = {{ point = [2, 2] }}
"#
        )
    };
    expect(
        &lay("{ point = [16, 16] }", "placement = { point = [16, 16] }"),
        "groups[0].placement.point",
        "no free (unblocked) cell for the ground unit(s) of group \"reapers\"",
    );
    expect(
        &lay("{ disk = [16, 16, 1] }", "placement = { point = [16, 16] }"),
        "groups[0].placement.disk",
        "no free",
    );
    // The air overlord may sit over the pit...
    Laydown::from_toml_str(
        &lay("{ point = [2, 30] }", "placement = { disk = [16, 16, 2] }"),
        SRC,
    )
    .unwrap();
    // ...but not when a ground group shares its point.
    let text = lay(
        "{ point = [0, 0] }",
        "placement = { rect = [14, 14, 18, 18] }",
    )
    .replace("placement = { point = [0, 0] }", "with = \"overlord\"");
    expect(&text, "groups[1].placement.rect", "no free");
}

#[test]
fn resolve_and_io_errors() {
    let e = Laydown::resolve(MapId::S3VsZ5, "/no/such/laydown.toml").unwrap_err();
    assert!(matches!(e, LaydownError::NotFound { .. }), "{e}");
    let e = Laydown::load("/no/such/laydown.toml").unwrap_err();
    assert!(e.to_string().contains("/no/such/laydown.toml"), "{e}");
    let dir = std::env::temp_dir().join(format!("laydown_err_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("mine.toml");
    std::fs::write(&p, base()).unwrap();
    let l = Laydown::resolve(MapId::S3VsZ5, p.to_str().unwrap()).unwrap();
    assert_eq!(l.name(), "mine");
    let e = Laydown::resolve(MapId::O1B10VsR1, p.to_str().unwrap()).unwrap_err();
    assert!(matches!(e, LaydownError::WrongMap { .. }), "{e}");
    assert!(e.to_string().contains("mine.toml"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(Laydown::builtin(MapId::S3VsZ5, "test9").is_err());
}

#[test]
fn every_builtin_parses_for_its_map() {
    for map in MapId::ALL {
        for name in firmware_sim::laydown::BUILTIN_NAMES {
            let l = Laydown::builtin(map, name).unwrap();
            assert_eq!((l.map(), l.name()), (map, name));
            assert!(!l.description().is_empty());
            let l2 = Laydown::resolve(map, name).unwrap();
            assert_eq!(l2.groups(), l.groups());
        }
    }
}

/// A valid 3s_vs_5z laydown whose zealots' choice follows the stalkers' choice.
fn follows_base() -> String {
    base()
        .replace(
            "placement = { point = [9, 16] }",
            "placement = { choice = [{ point = [9, 16] }, { point = [16, 9] }] }",
        )
        .replace(
            "placement = { point = [23, 16] }",
            "choice_follows = \"stalkers\"\nplacement = { choice = [{ point = [23, 16] }, { point = [16, 23] }] }",
        )
}

#[test]
fn choice_follows_problems() {
    let l = Laydown::from_toml_str(&follows_base(), SRC).unwrap();
    assert_eq!(l.groups()[1].follows, Some(0));
    let f = "groups[1].choice_follows";
    expect(
        &follows_base().replace(
            "choice_follows = \"stalkers\"",
            "choice_follows = \"nobody\"",
        ),
        f,
        "no group named \"nobody\"",
    );
    expect(
        &follows_base().replace("choice_follows = \"stalkers\"", "choice_follows = 3"),
        f,
        "expected a string, found an integer",
    );
    // The followed group has no choice.
    expect(
        &follows_base().replace(
            "placement = { choice = [{ point = [9, 16] }, { point = [16, 9] }] }",
            "placement = { disk = [9, 16, 2] }",
        ),
        f,
        "group \"stalkers\" has no choice to follow (its placement is a disk)",
    );
    // The following group has no choice.
    expect(
        &follows_base().replace(
            "placement = { choice = [{ point = [23, 16] }, { point = [16, 23] }] }",
            "placement = { point = [23, 16] }",
        ),
        f,
        "this group's placement is a point, but choice_follows needs a top-level choice",
    );
    expect(
        &follows_base().replace(
            "placement = { choice = [{ point = [23, 16] }, { point = [16, 23] }] }",
            "with = \"stalkers\"",
        ),
        f,
        "no choice of its own",
    );
    // Option counts differ.
    expect(
        &follows_base().replace(
            "{ point = [16, 23] }] }",
            "{ point = [16, 23] }, { point = [20, 20] }] }",
        ),
        f,
        "option counts differ: group \"stalkers\"'s choice has 2 options, this group's has 3",
    );
    // The followed group draws one index per unit.
    expect(
        &follows_base().replace(
            "shared = true\nplacement = { choice = [{ point = [9, 16] }",
            "shared = false\nplacement = { choice = [{ point = [9, 16] }",
        ),
        f,
        "group \"stalkers\" places its 3 units independently (shared = false), so it draws no single choice to follow",
    );
    // Weights on a following choice would do nothing.
    expect(
        &follows_base().replace(
            "{ point = [16, 23] }] }",
            "{ point = [16, 23] }], weights = [1, 3] }",
        ),
        "groups[1].placement.weights",
        "takes that group's index",
    );
    // Cycles: mutual, self, and through `around`.
    let mutual = follows_base().replace(
        "name = \"stalkers\"\n",
        "name = \"stalkers\"\nchoice_follows = \"zealots\"\n",
    );
    expect(
        &mutual,
        "groups[0].choice_follows",
        "reference cycle: stalkers -> zealots -> stalkers",
    );
    expect(
        &follows_base().replace(
            "choice_follows = \"stalkers\"",
            "choice_follows = \"zealots\"",
        ),
        f,
        "reference cycle: zealots -> zealots",
    );
    let around = follows_base().replace(
        "name = \"stalkers\"\n",
        "name = \"stalkers\"\naround = \"zealots\"\n",
    );
    expect(
        &around,
        "groups[0].around",
        "reference cycle: stalkers -> zealots -> stalkers",
    );
}

#[test]
fn choice_follows_a_group_that_takes_its_point_with_another() {
    // Zealots split into a `with` group and a group that tries to follow it.
    let text = follows_base().replace("count = 5", "count = 4")
        + r#"
[[groups]]
name = "lone"
kind = "zealot"
side = "enemy"
with = "stalkers"
"#;
    Laydown::from_toml_str(&text, SRC).unwrap();
    expect(
        &text.replace("choice_follows = \"stalkers\"", "choice_follows = \"lone\""),
        "groups[1].choice_follows",
        "group \"lone\" takes its point `with` group \"stalkers\" and draws no choice to follow",
    );
}

#[test]
fn start_jitter_problems() {
    expect(
        &format!("start_jitter = -0.5\n{}", base()),
        "start_jitter",
        "negative start jitter radius -0.5",
    );
    expect(
        &format!("start_jitter = \"big\"\n{}", base()),
        "start_jitter",
        "expected a number, found a string",
    );
    expect(
        &base().replace(
            "name = \"zealots\"\n",
            "name = \"zealots\"\nstart_jitter = -1\n",
        ),
        "groups[1].start_jitter",
        "negative start jitter radius -1",
    );
    let l = Laydown::from_toml_str(&format!("start_jitter = 2\n{}", base()), SRC).unwrap();
    assert_eq!(l.start_jitter(), 2.0);
    assert!(l.groups().iter().all(|g| g.start_jitter == 2.0));
}
