//! `Branch` ↔ `pb::Branch`, and a branch field of a message (an `i32` on the wire) to a `Branch`.

use crate::pb;
use mdd_common::spec::Branch;
use tonic::Status;

impl From<Branch> for pb::Branch {
    fn from(b: Branch) -> pb::Branch {
        match b {
            Branch::Sup => pb::Branch::Sup,
            Branch::Unsup => pb::Branch::Unsup,
        }
    }
}

impl TryFrom<pb::Branch> for Branch {
    type Error = Status;

    fn try_from(b: pb::Branch) -> Result<Branch, Status> {
        match b {
            pb::Branch::Sup => Ok(Branch::Sup),
            pb::Branch::Unsup => Ok(Branch::Unsup),
            pb::Branch::Unspecified => Err(Status::invalid_argument(
                "branch must be BRANCH_SUP or BRANCH_UNSUP (got BRANCH_UNSPECIFIED)",
            )),
        }
    }
}

/// The branch in field `field` of a message; anything but BRANCH_SUP or BRANCH_UNSUP is refused naming it.
pub fn branch_field(value: i32, field: &str) -> Result<Branch, Status> {
    match pb::Branch::try_from(value) {
        Ok(pb::Branch::Sup) => Ok(Branch::Sup),
        Ok(pb::Branch::Unsup) => Ok(Branch::Unsup),
        _ => Err(Status::invalid_argument(format!(
            "{field}: branch must be BRANCH_SUP or BRANCH_UNSUP (got {value})"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    #[test]
    fn branches_round_trip_and_others_are_refused_naming_the_field() {
        for b in [Branch::Sup, Branch::Unsup] {
            let wire = pb::Branch::from(b);
            assert_eq!(Branch::try_from(wire).unwrap(), b);
            assert_eq!(branch_field(wire as i32, "branch").unwrap(), b);
        }
        assert_eq!(pb::Branch::from(Branch::Unsup) as i32, 2);
        let s = Branch::try_from(pb::Branch::Unspecified).unwrap_err();
        assert_eq!(s.code(), Code::InvalidArgument);
        for v in [0, 3, -1] {
            let s = branch_field(v, "header.branch").unwrap_err();
            assert_eq!(s.code(), Code::InvalidArgument);
            assert_eq!(
                s.message(),
                format!("header.branch: branch must be BRANCH_SUP or BRANCH_UNSUP (got {v})")
            );
        }
    }
}
