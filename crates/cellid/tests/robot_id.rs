//! The robot identity's spellings and its serde form.

use cellid::RobotId;
use proptest::prelude::*;

#[test]
fn spellings_agree() {
    for r in RobotId::ALL {
        assert_eq!(RobotId::from_number(r.number()), Some(r));
        assert_eq!(RobotId::from_index(r.index()), Some(r));
        assert_eq!(RobotId::from_address(r.address()), Some(r));
        assert_eq!(u16::from(r.number()), r.address());
        assert_eq!(r.index() + 1, usize::from(r.number()));
        assert_ne!(r.other(), r);
        assert_eq!(r.other().other(), r);
        assert_eq!(r.to_string(), format!("robot {}", r.number()));
    }
    assert_eq!(RobotId::ALL.map(RobotId::number), [1, 2]);
    assert!(RobotId::One < RobotId::Two);
}

#[test]
fn serde_form_is_the_number() {
    assert_eq!(serde_json::to_string(&RobotId::One).unwrap(), "1");
    assert_eq!(serde_json::to_string(&RobotId::Two).unwrap(), "2");
    assert_eq!(serde_json::from_str::<RobotId>("2").unwrap(), RobotId::Two);
}

#[test]
fn refuses_other_numbers_clearly() {
    for text in ["0", "3", "255", "-1", "65536", "\"One\"", "1.0"] {
        let err = serde_json::from_str::<RobotId>(text).unwrap_err();
        assert!(
            err.to_string().contains("a robot number, 1 or 2"),
            "{text}: {err}"
        );
    }
}

#[test]
fn no_address_but_the_robots_names_a_robot() {
    for a in [0u16, 3, 255, 0xFFFF] {
        assert_eq!(RobotId::from_address(a), None);
    }
}

proptest! {
    #[test]
    fn number_round_trips_through_serde(n in any::<u8>()) {
        let text = n.to_string();
        match RobotId::from_number(n) {
            Some(r) => {
                prop_assert!(n == 1 || n == 2);
                prop_assert_eq!(r.number(), n);
                prop_assert_eq!(serde_json::from_str::<RobotId>(&text).unwrap(), r);
                prop_assert_eq!(serde_json::to_string(&r).unwrap(), text);
            }
            None => {
                prop_assert!(n != 1 && n != 2);
                prop_assert!(serde_json::from_str::<RobotId>(&text).is_err());
            }
        }
    }

    #[test]
    fn any_id_round_trips(r in prop::sample::select(RobotId::ALL.to_vec())) {
        let text = serde_json::to_string(&r).unwrap();
        prop_assert_eq!(serde_json::from_str::<RobotId>(&text).unwrap(), r);
        prop_assert_eq!(RobotId::from_number(r.number()), Some(r));
    }

    #[test]
    fn addresses_other_than_1_and_2_name_no_robot(a in any::<u16>()) {
        prop_assert_eq!(RobotId::from_address(a).is_some(), a == 1 || a == 2);
    }
}

#[test]
fn refuses_0_3_255() {
    for n in [0u8, 3, 255] {
        assert_eq!(RobotId::from_number(n), None);
        assert!(serde_json::from_str::<RobotId>(&n.to_string()).is_err());
    }
}
