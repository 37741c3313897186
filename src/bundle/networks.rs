//! Which networks a bundle has, and one table for per-network things.
//!
//! Every per-network collection of the runtime (manifest entries, decoded
//! models, graphs, sessions, executors, reference MLPs) is a
//! [`Networks<T>`], indexed by [`NetworkId`], so none of them spells out the
//! six networks by name.

use std::fmt;
use std::ops::{Index, IndexMut};

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Which network of a bundle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NetworkId {
    VictimPolicy,
    VictimValue,
    AttackerPolicy,
    AttackerValue,
    Dynamics,
    /// Robust Sarsa critic of the victim (optional).
    RsQ,
}

impl NetworkId {
    /// Every network, in manifest order.
    pub const ALL: [NetworkId; 6] = [
        NetworkId::VictimPolicy,
        NetworkId::VictimValue,
        NetworkId::AttackerPolicy,
        NetworkId::AttackerValue,
        NetworkId::Dynamics,
        NetworkId::RsQ,
    ];

    /// The key under `networks` in `bundle.json`.
    pub fn name(self) -> &'static str {
        match self {
            NetworkId::VictimPolicy => "victim_policy",
            NetworkId::VictimValue => "victim_value",
            NetworkId::AttackerPolicy => "attacker_policy",
            NetworkId::AttackerValue => "attacker_value",
            NetworkId::Dynamics => "dynamics",
            NetworkId::RsQ => "rs_q",
        }
    }

    /// Whether every bundle must ship this network.
    pub fn required(self) -> bool {
        self != NetworkId::RsQ
    }

    /// The slot of this network in a [`Networks`] table (its place in [`NetworkId::ALL`]).
    fn slot(self) -> usize {
        self as usize
    }
}

impl fmt::Display for NetworkId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One `T` per network a bundle has; absent networks have none.
///
/// Iteration is in [`NetworkId::ALL`] order, which is also the order files
/// are written and checked in, so it never depends on a hash. Indexing with
/// an absent network panics: use [`Networks::get`] for the optional `rs_q`.
///
/// As a manifest field it serialises as the `networks` object of
/// `bundle.json`: one key per present network, absent ones omitted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Networks<T> {
    slots: [Option<T>; 6],
}

impl<T> Default for Networks<T> {
    fn default() -> Self {
        Networks {
            slots: std::array::from_fn(|_| None),
        }
    }
}

impl<T> Networks<T> {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    pub fn get(&self, id: NetworkId) -> Option<&T> {
        self.slots[id.slot()].as_ref()
    }

    pub fn get_mut(&mut self, id: NetworkId) -> Option<&mut T> {
        self.slots[id.slot()].as_mut()
    }

    /// Sets (or, with `None`, removes) one network's entry.
    pub fn set(&mut self, id: NetworkId, value: Option<T>) {
        self.slots[id.slot()] = value;
    }

    /// Sets one network's entry; returns the one it replaces.
    pub fn insert(&mut self, id: NetworkId, value: T) -> Option<T> {
        self.slots[id.slot()].replace(value)
    }

    /// Removes one network's entry and returns it.
    pub fn remove(&mut self, id: NetworkId) -> Option<T> {
        self.slots[id.slot()].take()
    }

    pub fn contains(&self, id: NetworkId) -> bool {
        self.slots[id.slot()].is_some()
    }

    /// One network's entry, made by `make` if it has none yet (lazily built
    /// executors and sessions).
    pub fn get_or_insert_with(&mut self, id: NetworkId, make: impl FnOnce() -> T) -> &mut T {
        self.slots[id.slot()].get_or_insert_with(make)
    }

    /// How many networks have an entry.
    pub fn len(&self) -> usize {
        self.slots.iter().flatten().count()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The present networks and their entries, in [`NetworkId::ALL`] order.
    pub fn iter(&self) -> impl Iterator<Item = (NetworkId, &T)> {
        NetworkId::ALL
            .into_iter()
            .zip(&self.slots)
            .filter_map(|(id, v)| Some((id, v.as_ref()?)))
    }

    /// The present entries, in [`NetworkId::ALL`] order.
    pub fn values(&self) -> impl Iterator<Item = &T> {
        self.slots.iter().flatten()
    }

    /// The present entries, mutably, in [`NetworkId::ALL`] order.
    pub fn values_mut(&mut self) -> impl Iterator<Item = &mut T> {
        self.slots.iter_mut().flatten()
    }

    /// A table of the same networks with each entry mapped through `f`.
    pub fn map<U>(&self, mut f: impl FnMut(NetworkId, &T) -> U) -> Networks<U> {
        self.iter().map(|(id, v)| (id, f(id, v))).collect()
    }

    /// As [`Networks::map`], stopping at the first error (in
    /// [`NetworkId::ALL`] order).
    pub fn try_map<U, E>(
        &self,
        mut f: impl FnMut(NetworkId, &T) -> Result<U, E>,
    ) -> Result<Networks<U>, E> {
        self.iter().map(|(id, v)| Ok((id, f(id, v)?))).collect()
    }
}

impl<T> Index<NetworkId> for Networks<T> {
    type Output = T;

    fn index(&self, id: NetworkId) -> &T {
        self.get(id)
            .unwrap_or_else(|| panic!("the bundle has no {id} network"))
    }
}

impl<T> IndexMut<NetworkId> for Networks<T> {
    fn index_mut(&mut self, id: NetworkId) -> &mut T {
        self.get_mut(id)
            .unwrap_or_else(|| panic!("the bundle has no {id} network"))
    }
}

impl<T> FromIterator<(NetworkId, T)> for Networks<T> {
    fn from_iter<I: IntoIterator<Item = (NetworkId, T)>>(iter: I) -> Self {
        let mut table = Networks::new();
        for (id, v) in iter {
            table.insert(id, v);
        }
        table
    }
}

impl<T> IntoIterator for Networks<T> {
    type Item = (NetworkId, T);
    type IntoIter = std::iter::FilterMap<
        std::iter::Zip<std::array::IntoIter<NetworkId, 6>, std::array::IntoIter<Option<T>, 6>>,
        fn((NetworkId, Option<T>)) -> Option<(NetworkId, T)>,
    >;

    fn into_iter(self) -> Self::IntoIter {
        NetworkId::ALL
            .into_iter()
            .zip(self.slots)
            .filter_map(|(id, v)| Some((id, v?)))
    }
}

/// The `networks` object as written: one optional key per network, in
/// [`NetworkId::ALL`] order.
#[derive(Serialize)]
#[serde(rename = "Networks")]
struct WireRef<'a, T> {
    #[serde(skip_serializing_if = "Option::is_none")]
    victim_policy: Option<&'a T>,
    #[serde(skip_serializing_if = "Option::is_none")]
    victim_value: Option<&'a T>,
    #[serde(skip_serializing_if = "Option::is_none")]
    attacker_policy: Option<&'a T>,
    #[serde(skip_serializing_if = "Option::is_none")]
    attacker_value: Option<&'a T>,
    #[serde(skip_serializing_if = "Option::is_none")]
    dynamics: Option<&'a T>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rs_q: Option<&'a T>,
}

/// The `networks` object as read. Every key is optional here so a missing
/// required network is reported as `networks.<name>` by validation rather
/// than as a serde error; unknown keys are refused. Its parse errors say
/// "expected struct Networks", as they did when the manifest held this
/// struct itself.
#[derive(Deserialize)]
#[serde(
    rename = "Networks",
    expecting = "struct Networks",
    deny_unknown_fields
)]
struct Wire<T> {
    #[serde(default = "none")]
    victim_policy: Option<T>,
    #[serde(default = "none")]
    victim_value: Option<T>,
    #[serde(default = "none")]
    attacker_policy: Option<T>,
    #[serde(default = "none")]
    attacker_value: Option<T>,
    #[serde(default = "none")]
    dynamics: Option<T>,
    #[serde(default = "none")]
    rs_q: Option<T>,
}

fn none<T>() -> Option<T> {
    None
}

impl<T: Serialize> Serialize for Networks<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        WireRef {
            victim_policy: self.get(NetworkId::VictimPolicy),
            victim_value: self.get(NetworkId::VictimValue),
            attacker_policy: self.get(NetworkId::AttackerPolicy),
            attacker_value: self.get(NetworkId::AttackerValue),
            dynamics: self.get(NetworkId::Dynamics),
            rs_q: self.get(NetworkId::RsQ),
        }
        .serialize(s)
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Networks<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let w = Wire::<T>::deserialize(d)?;
        Ok(Networks {
            slots: [
                w.victim_policy,
                w.victim_value,
                w.attacker_policy,
                w.attacker_value,
                w.dynamics,
                w.rs_q,
            ],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_follow_all_order() {
        for (i, id) in NetworkId::ALL.into_iter().enumerate() {
            assert_eq!(id.slot(), i);
        }
        let t: Networks<usize> = [(NetworkId::RsQ, 5), (NetworkId::VictimValue, 1)]
            .into_iter()
            .collect();
        let ids: Vec<_> = t.iter().map(|(id, &v)| (id, v)).collect();
        assert_eq!(ids, [(NetworkId::VictimValue, 1), (NetworkId::RsQ, 5)]);
        assert_eq!(t[NetworkId::RsQ], 5);
        assert_eq!(t.get(NetworkId::Dynamics), None);
        assert_eq!(t.len(), 2);
        let owned: Vec<_> = t.into_iter().collect();
        assert_eq!(owned, [(NetworkId::VictimValue, 1), (NetworkId::RsQ, 5)]);
    }

    #[test]
    fn serialises_present_networks_only() {
        let mut t = Networks::new();
        t.insert(NetworkId::Dynamics, 2);
        t.insert(NetworkId::VictimPolicy, 1);
        let text = serde_json::to_string(&t).unwrap();
        assert_eq!(text, r#"{"victim_policy":1,"dynamics":2}"#);
        assert_eq!(serde_json::from_str::<Networks<i32>>(&text).unwrap(), t);
        let e = serde_json::from_str::<Networks<i32>>(r#"{"policy": 1}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `policy`"), "{e}");
        let e = serde_json::from_str::<Networks<i32>>("5").unwrap_err();
        assert!(e.to_string().contains("expected struct Networks"), "{e}");
    }
}
