// The "Flights" view beside the live one: the flight list with its import control (#/flights) and one
// flight's review (#/flights/<id>). The review's plots are made the first time a flight is opened, when
// their view is shown (uPlot sizes a chart by its element).

import { byId } from "./dom";
import { FlightImport } from "./flightimport";
import { FlightList } from "./flightlist";
import { FlightReview } from "./review";
import type { Route } from "./router";

export class FlightsView {
  private readonly listView = byId("flights-view");
  private readonly reviewView = byId("review-view");
  private readonly list: FlightList;
  private review: FlightReview | null = null;

  constructor(private readonly token: () => string) {
    this.list = new FlightList(token);
    new FlightImport(token, () => void this.list.refresh());
  }

  /** Show the part of the view ``route`` names (nothing for the live view). */
  show(route: Route): void {
    this.listView.hidden = route.view !== "flights";
    this.reviewView.hidden = route.view !== "flight";
    if (route.view === "flights") void this.list.refresh();
    if (route.view === "flight") {
      this.review ??= new FlightReview(this.token);
      void this.review.open(route.id);
    } else {
      this.review?.close();
    }
  }
}
