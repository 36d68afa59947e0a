//! A fleet across hosts, as files: the fleet's private CA, one certificate per host and role,
//! the routers' Zenoh files with mutual TLS and access control, and each host's Zenoh file for
//! its role. `wmwatch certs` parses the flags into a [`Plan`], calls [`bundle`] and writes
//! what it returns; nothing here touches the file system.
//!
//! Certificates are X.509 v3 (ECDSA P-256, rcgen on ring): the CA with `basicConstraints CA`,
//! the router with `serverAuth` and its addresses as subject alternative names, every client
//! with `clientAuth`. A client's common name is `<role>.<name>`, and that is what the router's
//! access control matches on:
//!
//! | role | may |
//! |---|---|
//! | `robots.<host>` | publish frames, status, latents and scores, and declare liveliness, of its own robots only |
//! | `scorer.<host>` | take every robot's latents, publish every robot's scores |
//! | `alerter.<host>` | take scores, publish alarms, serve the alarm history, declare its liveliness |
//! | `technician.<name>` | subscribe to alarms and to the robots' stream status, query the history, see liveliness |
//! | `guest.<name>` | nothing (a valid certificate with no right: to check that access control is on) |
//!
//! A client with a site (`@NAME`) connects to that site router instead: it holds their rights
//! and links up to the central router (the first router address) over mutual TLS, with one
//! certificate (`router.<NAME>`, server and client use). The central router trusts a site
//! router for everything under the fleet, both ways, and the site router the central one
//! (`wmwatch-router`) the same: access control happens at the edge.
//!
//! Everything else is denied, to every subject, in both directions ([`acl`]).

pub mod acl;
mod bundle;
pub mod pki;
mod plan;
pub mod zenoh_files;

pub use bundle::{BundleError, CA_FOLDER, OutputFile, ROUTER_FOLDER, bundle, host_folder};
pub use plan::{Address, AddressError, Client, Name, NameError, Plan, PlanError, Role, Site, SpecError};
