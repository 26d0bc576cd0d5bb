//! Which sensor a data stream comes from, from its first packets: the product byte, the bank
//! layout of the blocks and the spacing of the packet timestamps.
//!
//! A product byte alone does not name the model (some VLP-16 firmware sends 0x21, the HDL-32E's
//! id), so for the 16/32-laser models the packet spacing decides: VLP-16 1327 us, VLP-32C 664 us,
//! HDL-32E 553 us in single-return mode, half that in dual. The bank layout names the HDL-64E and
//! the VLS-128 on its own. [`StreamEvidence::check`] tests a configured model against the
//! evidence; [`StreamEvidence::identify`] picks one when none is configured.

use core::fmt;

use super::model::{BankLayout, SensorModel};
use super::packet::{Bank, DataPacket, ProductId, ReturnMode, MICROS_PER_HOUR};

/// Packets observed before the verdict (four timestamp spacings).
pub(crate) const IDENTIFY_PACKETS: u32 = 5;

/// Relative tolerance on the packet spacing.
const SPACING_TOLERANCE: f32 = 0.1;

/// Spacings longer than this are not consecutive packets of a running sensor (us).
const MAX_SPACING_US: u32 = 100_000;

/// 16/32-laser models, told apart by the packet spacing (then the product byte).
const UPPER_BANK_MODELS: [SensorModel; 4] =
    [SensorModel::Vlp16, SensorModel::Vlp16HiRes, SensorModel::Vlp32c, SensorModel::Hdl32e];

/// What the first packets of a stream say about its sensor.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StreamEvidence {
    packets: u32,
    product: Option<u8>,
    dual: bool,
    layout: Option<BankLayout>,
    last_timestamp: Option<u32>,
    min_spacing_us: Option<u32>,
}

/// The stream contradicts the configured model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMismatch {
    /// The configured model.
    pub configured: SensorModel,
    /// What contradicts it.
    pub(crate) reason: String,
    /// What the stream says, in words.
    pub(crate) evidence: String,
    /// The model the stream fits, if one does.
    pub fits: Option<SensorModel>,
}

impl fmt::Display for ModelMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the stream is not from a {}: {} ({})", self.configured.name(), self.reason, self.evidence)?;
        if let Some(m) = self.fits {
            write!(f, "; it fits a {}", m.name())?;
        }
        Ok(())
    }
}

impl StreamEvidence {
    /// Takes in one valid data packet.
    pub(crate) fn observe(&mut self, packet: &DataPacket<'_>) {
        self.packets += 1;
        let ts = packet.timestamp_us();
        if let Some(prev) = self.last_timestamp {
            let delta = ((ts as u64 + MICROS_PER_HOUR as u64 - prev as u64) % MICROS_PER_HOUR as u64) as u32;
            if delta > 0 && delta < MAX_SPACING_US {
                self.min_spacing_us = Some(self.min_spacing_us.map_or(delta, |m| m.min(delta)));
            }
        }
        self.last_timestamp = Some(ts);
        if self.product.is_none() {
            self.product = Some(packet.as_bytes()[super::packet::PRODUCT_ID_OFFSET]);
            self.dual = packet.return_mode() == ReturnMode::Dual;
        }
        let layout = layout_of(packet);
        // The widest layout seen wins: one packet of a four-bank stream says four banks.
        let rank = |l: BankLayout| l as u8;
        if self.layout.is_none_or(|l| rank(layout) > rank(l)) {
            self.layout = Some(layout);
        }
    }

    /// Packets observed so far.
    pub(crate) fn packets(&self) -> u32 {
        self.packets
    }

    /// Whether enough packets were seen for a verdict.
    pub(crate) fn ready(&self) -> bool {
        self.packets >= IDENTIFY_PACKETS
    }

    /// The smallest spacing seen between consecutive packets (us).
    pub fn min_spacing_us(&self) -> Option<u32> {
        self.min_spacing_us
    }

    /// Whether the packet spacing fits `model` (`None`: not measured, or not a 16/32-laser model).
    pub(crate) fn spacing_fits(&self, model: SensorModel) -> Option<bool> {
        if !UPPER_BANK_MODELS.contains(&model) {
            return None;
        }
        let got = self.min_spacing_us? as f32;
        let want = model.packet_period_us(self.dual);
        Some((got - want).abs() <= SPACING_TOLERANCE * want)
    }

    /// Checks `configured` against the evidence.
    pub(crate) fn check(&self, configured: SensorModel) -> Result<(), ModelMismatch> {
        let mismatch = |reason: String| ModelMismatch {
            configured,
            reason,
            evidence: self.describe(),
            fits: self.identify().filter(|m| *m != configured),
        };
        if let Some(layout) = self.layout {
            if layout != configured.bank_layout() {
                return Err(mismatch(format!(
                    "its blocks carry {}, a {} sends {}",
                    layout.describe(),
                    configured.name(),
                    configured.bank_layout().describe()
                )));
            }
        }
        if !configured.has_factory_bytes() {
            return Ok(());
        }
        let spacing = self.spacing_fits(configured);
        if spacing == Some(false) {
            return Err(mismatch(format!(
                "packets {} us apart, a {} sends one every {:.0} us",
                self.min_spacing_us.unwrap_or(0),
                configured.name(),
                configured.packet_period_us(self.dual)
            )));
        }
        let named = self.product.and_then(|b| SensorModel::from_product_id(ProductId::from_byte(b)));
        if let Some(named) = named {
            let compatible =
                named == configured || (configured == SensorModel::Vlp16HiRes && named == SensorModel::Vlp16);
            if !compatible && spacing != Some(true) {
                return Err(mismatch(format!("its product byte names a {}", named.name())));
            }
        }
        Ok(())
    }

    /// The model the evidence names, if it names one.
    pub(crate) fn identify(&self) -> Option<SensorModel> {
        match self.layout? {
            BankLayout::FourBanks => Some(SensorModel::Vls128),
            // S2 and S3 decode alike here; neither sends a product byte.
            BankLayout::UpperLower => Some(SensorModel::Hdl64eS3),
            BankLayout::Upper => {
                let named = self
                    .product
                    .and_then(|b| SensorModel::from_product_id(ProductId::from_byte(b)))
                    .filter(|m| UPPER_BANK_MODELS.contains(m));
                if self.min_spacing_us.is_none() {
                    return named;
                }
                let fits: Vec<SensorModel> =
                    UPPER_BANK_MODELS.into_iter().filter(|m| self.spacing_fits(*m) == Some(true)).collect();
                match named {
                    Some(m) if fits.contains(&m) => Some(m),
                    _ => fits.first().copied(),
                }
            }
        }
    }

    /// The evidence in words, e.g. "product byte 0x21 (HDL-32E), upper bank only, packets 553 us apart".
    pub(crate) fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(b) = self.product {
            let named = SensorModel::from_product_id(ProductId::from_byte(b));
            parts.push(match named {
                Some(m) => format!("product byte {b:#04x} ({})", m.name()),
                None => format!("product byte {b:#04x} (no known model)"),
            });
        }
        if let Some(l) = self.layout {
            parts.push(l.describe().to_string());
        }
        match self.min_spacing_us {
            Some(s) => parts.push(format!("packets {s} us apart{}", if self.dual { ", dual return" } else { "" })),
            None => parts.push("packet spacing not measured".to_string()),
        }
        parts.join(", ")
    }
}

/// The bank layout one packet shows.
fn layout_of(packet: &DataPacket<'_>) -> BankLayout {
    let mut layout = BankLayout::Upper;
    for block in packet.blocks().take(packet.blocks_in_use()) {
        match block.bank() {
            Bank::Third | Bank::Fourth => return BankLayout::FourBanks,
            Bank::Lower => layout = BankLayout::UpperLower,
            Bank::Upper => {}
        }
    }
    layout
}
